"""`eyehand bench fleet`: how many rigs at 30 frames/s one reward service sustains on this machine.

One reward service process serves rigs fleet-0..fleet-(M-1) (`eyehand run reward --rigs ...`);
this process publishes synthetic frames (580x580 RGB by default) at 30 fps per rig and, like a
controller, queries `reward/pair` for the newest frame of each rig a few times a second. Rigs
are added step by step until the service falls behind: frames it never processed (no monitoring
vector came back), a frame-to-vector lag or pair-query latency over the limit, or failed queries.
Every figure is measured on the machine it runs on, publisher and service sharing its cores.

One run measures the service with batched inference (the service's default window) and with
batching off (`--batch-window 0`) side by side, on the CPU and, where one is present, on CUDA.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from schemas import RewardPairQuery, RewardPairReply, RewardVector
from schemas import keys as K
from services.bus import Bus, BusSettings, QueryTimeout, RemoteError, free_loopback_port

RIG_PREFIX = "fleet-"
STREAM_GAP = 2  # the service's default: it streams R(seq-2 -> seq) for seq > 2


class BenchError(RuntimeError):
    """The bench could not run (service did not start, bad setting)."""


@dataclass
class Limits:
    """When a step counts as sustained."""

    max_drop: float = 0.02  # share of frames without a vector back, and of failed queries
    max_lag_ms: float = 100.0  # p95 frame published -> its monitoring vector received
    max_query_ms: float = 100.0  # p95 pair query for the newest frame -> reply
    min_send_share: float = 0.95  # the publisher itself must keep the rate, or the step says nothing


@dataclass
class StepResult:
    rigs: int
    fps_target: float
    frames_sent: int = 0
    frames_expected: int = 0  # sent frames that should have produced a vector
    vectors: int = 0
    send_fps: float = 0.0  # achieved per rig
    lag_ms_p50: float = float("nan")
    lag_ms_p95: float = float("nan")
    queries: int = 0
    query_failures: int = 0
    query_ms_p50: float = float("nan")
    query_ms_p95: float = float("nan")
    failure_examples: list[str] = field(default_factory=list)
    service_cpu_ms: float = float("nan")  # the service's CPU time (user + system) per frame sent


    @property
    def processed(self) -> float:
        return self.vectors / self.frames_expected if self.frames_expected else 0.0


def judge(r: StepResult, lim: Limits) -> tuple[bool | None, str]:
    """(True, "") sustained; (False, why) the service fell behind; (None, why) it kept up with what
    it got, but the publisher (same machine) could not produce the rate, so the step proves nothing."""
    slow_pub = r.send_fps < lim.min_send_share * r.fps_target
    why = [f"publisher reached only {r.send_fps:.1f} of {r.fps_target:g} fps per rig"] if slow_pub else []
    if r.processed < 1 - lim.max_drop:
        why.append(f"{100 * (1 - r.processed):.1f}% frames unprocessed")
    if not r.lag_ms_p95 <= lim.max_lag_ms:
        why.append(f"frame->vector lag p95 {r.lag_ms_p95:.0f} ms > {lim.max_lag_ms:g}")
    if r.queries and r.query_failures > lim.max_drop * r.queries:
        why.append(f"{r.query_failures}/{r.queries} pair queries failed")
    if r.queries and not r.query_ms_p95 <= lim.max_query_ms:
        why.append(f"pair query p95 {r.query_ms_p95:.0f} ms > {lim.max_query_ms:g}")
    if slow_pub and len(why) == 1:
        return None, why[0]
    return (not why), "; ".join(why)


def rig_counts(max_rigs: int) -> list[int]:
    """1, 2, 3, 4, 6, 8, 10, 12, 16, 20, 24, 32, 40, 48, 64 ... up to max_rigs."""
    out, n = [], 1
    while n <= max_rigs:
        out.append(n)
        n = n + 1 if n < 4 else n + 2 if n < 12 else n + 4 if n < 24 else n + 8
    return out


def _percentile(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else float("nan")


class Fleet:
    """This process's side: publishers and query client for every rig, with the bookkeeping."""

    def __init__(self, bus: Bus, max_rigs: int, size: int, camera: str = "main"):
        self.bus, self.camera = bus, camera
        self.rigs = [f"{RIG_PREFIX}{i}" for i in range(max_rigs)]
        self.pubs = {rig: bus.publisher(K.camera_frame(rig, camera)) for rig in self.rigs}
        rng = np.random.default_rng(0)
        # Two images alternate so that every state change is a real one (cost does not depend on content).
        self.images = [rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for _ in range(2)]
        self.sent: dict[str, dict[int, float]] = {rig: {} for rig in self.rigs}
        self.lags: dict[str, list[float]] = {rig: [] for rig in self.rigs}
        self.lock = threading.Lock()
        self.vectors_seen = 0
        for rig in self.rigs:
            bus.subscribe(K.reward_vector(rig), RewardVector, lambda m, _k, rig=rig: self._on_vector(rig, m))

    def _on_vector(self, rig: str, m: RewardVector) -> None:
        t = time.perf_counter()
        with self.lock:
            self.vectors_seen += 1
            t0 = self.sent[rig].get(m.seq_b[0])
            if t0 is not None:
                self.lags[rig].append((t - t0) * 1e3)

    def quiesce(self, quiet_s: float = 0.3, timeout_s: float = 15.0) -> None:
        """Wait until the service has worked off any backlog (no vector for `quiet_s`)."""
        end = time.monotonic() + timeout_s
        last = -1
        while time.monotonic() < end:
            with self.lock:
                now = self.vectors_seen
            if now == last:
                return
            last = now
            time.sleep(quiet_s)

    def step(self, n: int, fps: float, seconds: float, query_hz: float, drain_s: float = 1.0,
             cpu_s: Callable[[], float] = lambda: float("nan")) -> StepResult:
        """`cpu_s()`: the service's CPU seconds so far, for its cost per frame."""
        rigs = self.rigs[:n]
        self.quiesce()
        cpu0 = cpu_s()
        with self.lock:
            for rig in rigs:
                self.sent[rig].clear()
                self.lags[rig].clear()
        res = StepResult(rigs=n, fps_target=fps)
        stop = threading.Event()
        qlat: list[float] = []
        qfail: list[str] = []

        def query_loop() -> None:
            period = 1.0 / (query_hz * n)
            i, next_t = 0, time.perf_counter()
            while not stop.is_set():
                rig = rigs[i % n]
                i += 1
                seq = self.pubs[rig].seq
                if seq > 2:
                    t0 = time.perf_counter()
                    q = RewardPairQuery(cameras=[self.camera], seq_a=[seq - 2], seq_b=[seq])
                    try:
                        reply = self.bus.query(K.reward_pair(rig), q, RewardPairReply, timeout=2.0)
                        ok, why = reply.ok, reply.error
                    except (QueryTimeout, RemoteError) as exc:
                        ok, why = False, str(exc)
                    qlat.append((time.perf_counter() - t0) * 1e3)
                    if not ok:
                        qfail.append(f"{rig}: {why}")
                next_t += period
                stop.wait(max(0.0, next_t - time.perf_counter()))

        qthread = threading.Thread(target=query_loop, daemon=True) if query_hz > 0 else None
        period = 1.0 / fps
        t_start = time.perf_counter()
        if qthread:
            qthread.start()
        k, sent = 0, 0
        while True:
            tick = t_start + k * period
            if tick - t_start >= seconds:
                break
            delay = tick - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            for j, rig in enumerate(rigs):
                img = self.images[(k + j) % 2]
                t = time.perf_counter()
                seq = self.pubs[rig].put_frame(self.camera, img)
                with self.lock:
                    self.sent[rig][seq] = t
                sent += 1
                if seq > STREAM_GAP:
                    res.frames_expected += 1
            k += 1
        t_end = time.perf_counter()
        time.sleep(drain_s)  # vectors of the last frames still in flight
        stop.set()
        if qthread:
            qthread.join(5)
        self.quiesce()  # a backlog worked off after the drain is this step's cost too
        res.service_cpu_ms = (cpu_s() - cpu0) * 1e3 / sent if sent else float("nan")
        with self.lock:
            lags = [x for rig in rigs for x in self.lags[rig]]
        res.frames_sent = sent
        res.send_fps = sent / n / max(t_end - t_start, 1e-9) if sent else 0.0
        res.vectors = len(lags)
        res.lag_ms_p50, res.lag_ms_p95 = _percentile(lags, 50), _percentile(lags, 95)
        res.queries, res.query_failures = len(qlat), len(qfail)
        res.query_ms_p50, res.query_ms_p95 = _percentile(qlat, 50), _percentile(qlat, 95)
        res.failure_examples = qfail[:3]
        return res


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc; NaN elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def tiny_model(path: Path, size: int, input: str = "state") -> Path:
    """An untrained task function shaped like a trained one (3 conv + 2 fc, d=3): same cost."""
    from services.reward.model import TaskFunction, save_model

    save_model(path, TaskFunction(d=3, in_channels=3, size=size, input=input),
               {"task": "bench", "input": {"size": size, "colour": "rgb", "crop": None, "gap": 2}})
    return path


def start_service(model: Path, rigs: list[str], port: int, device: str, log_path: Path, threads: int = 0,
                  batch_window: float | None = None) -> subprocess.Popen:
    log = open(log_path, "w")
    cmd = [sys.executable, "-m", "tools.cli", "run", "reward", "--model", str(model), "--device", device,
           "--rigs", ",".join(rigs), "--port", str(port), "--rig", "bench-host", "--threads", str(threads)]
    if batch_window is not None:
        cmd += ["--batch-window", f"{batch_window:g}"]
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def default_window() -> float:
    from services.reward.config import RewardSettings

    return RewardSettings.model_fields["batch_window_ms"].default


def parse_windows(text: str) -> list[float]:
    """`5,0` -> [5.0, 0.0]; `default` stands for the service's default window."""
    out = []
    for part in (p.strip() for p in text.split(",")):
        try:
            out.append(default_window() if part == "default" else float(part))
        except ValueError:
            raise BenchError(f"--batch-window {text!r} is invalid: give windows in ms, e.g. default,0") from None
    if not out or any(not 0 <= w <= 1000 for w in out):
        raise BenchError(f"--batch-window {text!r} is invalid: each window 0..1000 ms")
    return out


def parse_devices(text: str) -> list[str]:
    """`auto`: the CPU, and CUDA too where a GPU is present; else a comma list (cpu, cuda, cuda:N)."""
    if text != "auto":
        return [d.strip() for d in text.split(",") if d.strip()]
    import torch

    return ["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[0]
    parser.add_argument("--fps", type=float, default=30.0, help="frames per second per rig (default: %(default)s)")
    parser.add_argument("--size", type=int, default=580, help="frame side in pixels (default: %(default)s)")
    parser.add_argument("--model", type=Path, default=None,
                        help="task-function file to serve (default: an untrained one of --model-size px, same cost)")
    parser.add_argument("--model-size", type=int, default=112,
                        help="input side of the default model (default: %(default)s, eyehand train's default)")
    parser.add_argument("--model-input", choices=("state", "change"), default="state",
                        help="input of the default model (default: %(default)s, eyehand train's default)")
    parser.add_argument("--device", default="auto",
                        help="reward service devices, comma-separated: cpu, cuda, cuda:N; auto: cpu, and cuda where a "
                             "GPU is present (default: %(default)s)")
    parser.add_argument("--threads", type=int, default=1, help="reward service torch threads, 0: one per core (default: %(default)s)")
    parser.add_argument("--batch-window", default="default,0", metavar="MS[,MS...]",
                        help="reward service batch windows to measure side by side on each device; default: the "
                             "service's own; 0: batching off (default: %(default)s)")
    parser.add_argument("--max-rigs", type=int, default=32, help="stop adding rigs here (default: %(default)s)")
    parser.add_argument("--seconds", type=float, default=3.0, help="measured seconds per step (default: %(default)s)")
    parser.add_argument("--query-hz", type=float, default=5.0, help="pair queries per second per rig (default: %(default)s)")
    parser.add_argument("--max-lag-ms", type=float, default=100.0, help="limit on p95 frame->vector lag (default: %(default)s)")
    parser.add_argument("--max-query-ms", type=float, default=100.0, help="limit on p95 pair-query latency (default: %(default)s)")
    parser.add_argument("--max-drop", type=float, default=0.02, help="limit on unprocessed frames and failed queries (default: %(default)s)")
    parser.add_argument("--port", type=int, default=None, help="private loopback bus port (default: a free one)")
    parser.add_argument("--json", type=Path, default=None, help="also write the steps as JSON here")


def _check(args: argparse.Namespace) -> None:
    for name, lo, hi in (("fps", 1, 240), ("size", 16, 4096), ("model_size", 16, 512), ("max_rigs", 1, 64), ("threads", 0, 256),
                         ("seconds", 0.5, 120), ("query_hz", 0, 100), ("max_lag_ms", 1, 10_000),
                         ("max_query_ms", 1, 10_000), ("max_drop", 0, 1)):
        v = getattr(args, name)
        if not lo <= v <= hi:
            raise BenchError(f"--{name.replace('_', '-')} {v:g} is out of range {lo:g}..{hi:g}")
    if args.model is not None and not args.model.is_file():
        raise BenchError(f"model file {args.model} does not exist")


def run_pass(args: argparse.Namespace, model: Path, device: str, window: float, log_path: Path, lim: Limits) -> dict:
    """Start a reward service with this device and batch window, add rigs until it falls behind."""
    port = args.port or free_loopback_port()
    rigs = [f"{RIG_PREFIX}{i}" for i in range(args.max_rigs)]
    results: list[dict] = []
    best, verdict = 0, "reached --max-rigs"
    service = start_service(model, rigs, port, device, log_path, args.threads, window)
    try:
        with Bus(BusSettings.loopback(port, rig="bench"), service="bench") as bus:
            deadline = time.monotonic() + 90
            while not bus.alive_now(K.alive_of(rigs[-1], "reward"), timeout=0.5):
                if service.poll() is not None or time.monotonic() > deadline:
                    raise BenchError(f"reward service did not come up:\n{log_path.read_text()[-3000:]}")
            fleet = Fleet(bus, args.max_rigs, args.size)
            fleet.step(1, args.fps, 1.0, args.query_hz, drain_s=0.3)  # warm-up: first inference, JIT paths
            counts = rig_counts(args.max_rigs)
            print(f"{device}, batch window {window:g} ms:", flush=True)
            print(f"{'rigs':>4} {'sent fps/rig':>12} {'processed':>9} {'lag p50/p95 ms':>15} {'query p50/p95 ms':>17} "
                  f"{'queries failed':>14} {'cpu ms/frame':>12}  verdict", flush=True)
            retried = False
            bar = tqdm(total=len(counts), desc=f"bench fleet {device} {window:g} ms", unit="step", file=sys.stderr)
            i = 0
            while i < len(counts):
                n = counts[i]
                r = fleet.step(n, args.fps, args.seconds, args.query_hz, cpu_s=lambda: process_cpu_s(service.pid))
                ok, why = judge(r, lim)
                results.append({**asdict(r), "processed": r.processed, "sustained": ok, "why": why})
                print(f"{n:>4} {r.send_fps:>12.1f} {100 * r.processed:>8.1f}% {r.lag_ms_p50:>7.1f}/{r.lag_ms_p95:<7.1f} "
                      f"{r.query_ms_p50:>8.1f}/{r.query_ms_p95:<8.1f} {r.query_failures:>6}/{r.queries:<7} {r.service_cpu_ms:>12.2f}  "
                      f"{'ok' if ok else 'publisher-limited' if ok is None else 'behind'}{': ' + why if why else ''}",
                      flush=True)
                if ok:
                    best, retried, i = n, False, i + 1
                    bar.update(1)
                    continue
                if not retried:  # a shared machine hiccups: one more try before the verdict
                    retried = True
                    continue
                verdict = f"{n} rigs: {why}"
                break
            bar.close()
    finally:
        service.terminate()
        try:
            service.wait(10)
        except subprocess.TimeoutExpired:
            service.kill()
    costs = [r["service_cpu_ms"] for r in results if r["sustained"] and r["rigs"] >= 2 and np.isfinite(r["service_cpu_ms"])]
    cpu_ms = float(np.median(costs)) if costs else float("nan")
    return {"device": device, "batch_window_ms": window, "sustained_rigs": best, "verdict": verdict,
            "service_cpu_ms_per_frame": cpu_ms, "steps": results}


def run(args: argparse.Namespace) -> int:
    try:
        _check(args)
        windows, devices = parse_windows(args.batch_window), parse_devices(args.device)
    except BenchError as exc:
        print(f"eyehand bench fleet: {exc}", file=sys.stderr)
        return 2
    lim = Limits(max_drop=args.max_drop, max_lag_ms=args.max_lag_ms, max_query_ms=args.max_query_ms)
    passes: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="eyehand-bench-fleet-") as tmp:
        model = args.model or tiny_model(Path(tmp) / "bench.safetensors", args.model_size, args.model_input)
        try:
            for device in devices:
                for window in windows:
                    passes.append(run_pass(args, model, device, window, Path(tmp) / f"reward-{len(passes)}.log", lim))
        except BenchError as exc:
            print(f"eyehand bench fleet: {exc}", file=sys.stderr)
            return 1
    src = f"model {args.model}" if args.model else f"untrained {args.model_size} px {args.model_input}-input task function (d=3)"
    load = os.getloadavg()[0]
    cores = os.cpu_count() or 1
    if load > 0.5 * cores:  # other work on the same cores makes the figure a lower bound
        print(f"note: load average was {load:.1f} on {cores} cores when the bench ended: other processes shared the CPU")
    threads = f"{args.threads} torch thread{'s' if args.threads != 1 else ''}" if args.threads else "torch threads: one per core"
    for p in passes:
        best = p["sustained_rigs"]
        print(f"one reward service ({p['device']}, {threads}, batch window {p['batch_window_ms']:g} ms, {src}) sustains "
              f"{best} rig{'s' if best != 1 else ''} at {args.fps:g} fps of {args.size}x{args.size} frames on this machine "
              f"(limit: {p['verdict']})")
        if np.isfinite(p["service_cpu_ms_per_frame"]):  # what the service alone would sustain with every core to itself
            print(f"  the service spent {p['service_cpu_ms_per_frame']:.2f} ms of CPU per frame (median of the sustained steps "
                  f"from 2 rigs): {cores} cores to itself would carry about "
                  f"{cores * 1e3 / p['service_cpu_ms_per_frame'] / args.fps:.0f} rigs")
    for device in devices:
        on = [p for p in passes if p["device"] == device and p["batch_window_ms"] > 0]
        off = [p for p in passes if p["device"] == device and p["batch_window_ms"] == 0]
        if on and off and off[0]["sustained_rigs"]:
            ratio = on[0]["sustained_rigs"] / off[0]["sustained_rigs"]
            print(f"{device}: batching ({on[0]['batch_window_ms']:g} ms) sustains {ratio:.2f}x the rigs of batching off")
    if args.json:
        args.json.write_text(json.dumps({"fps": args.fps, "size": args.size, "model": src, "threads": args.threads,
                                         "loadavg_1min": load, "cores": cores, "limits": asdict(lim), "passes": passes},
                                        indent=2))
    return 0


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="eyehand bench fleet")
    add_arguments(_p)
    raise SystemExit(run(_p.parse_args()))
