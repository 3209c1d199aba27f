"""`eyehand bench bus`: 1 MB frames through our codec and bus helpers vs bare zenoh-python.

Two OS processes on a private loopback port: this one sends, an echo process sends back.
Targets (issue 2): our round trip at most 1.3x bare, our throughput at least 0.8x bare.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh

from schemas import Frame
from services.bus import Bus, BusSettings
from services.bus.session import zenoh_config

PING, PONG, FLOOD, COUNT = "bench/ping", "bench/pong", "bench/flood", "bench/count"
LINK_TIMEOUT_S = 20.0
ANSWER_TIMEOUT_S = 10.0


def _image(nbytes: int) -> np.ndarray:
    side = int((nbytes / 3) ** 0.5)
    return np.random.default_rng(0).integers(0, 256, (side, side, 3), dtype=np.uint8)


def echo_main(port: int, mode: str) -> None:
    """The far end: echo pings, count floods, reply to count queries."""
    settings = BusSettings.loopback(port)
    received = {"n": 0, "first": 0.0, "last": 0.0}
    if mode == "ours":
        bus = Bus(settings, service="bench-echo")
        pong = bus.publisher(PONG, express=True)
        bus.subscribe(PING, Frame, lambda f, _k: pong.put_frame(f.camera, f.image()))

        def on_flood(f: Frame, _k: str) -> None:
            _count(received)

        bus.subscribe(FLOOD, Frame, on_flood)
        session = bus.session
    else:
        session = zenoh.open(zenoh_config(settings))
        zpong = session.declare_publisher(PONG, express=True)
        session.declare_subscriber(PING, lambda s: zpong.put(s.payload.to_bytes()))
        session.declare_subscriber(FLOOD, lambda s: (s.payload.to_bytes(), _count(received)))
    session.declare_queryable(COUNT, lambda q: (q.reply(COUNT, json.dumps(received).encode()), q.drop()))
    print("ready", flush=True)
    sys.stdin.read()  # parent closes stdin to stop us
    session.close()


def _count(received: dict) -> None:
    now = time.perf_counter()
    if received["n"] == 0:
        received["first"] = now
    received["n"] += 1
    received["last"] = now


def _measure(port: int, mode: str, image: np.ndarray, n_rtt: int, n_flood: int) -> dict:
    echo = subprocess.Popen(
        [sys.executable, "-m", "tools.bench_bus", "--echo", mode, "--port", str(port)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=os.environ.copy(),
    )
    try:
        assert echo.stdout.readline().strip() == "ready"
        got = threading.Event()
        with Bus(BusSettings.loopback(port), service="bench") as bus:
            if mode == "ours":
                ping = bus.publisher(PING, express=True)
                flood = bus.publisher(FLOOD)
                bus.subscribe(PONG, Frame, lambda f, _k: got.set())
                send_ping = lambda: ping.put_frame("bench", image)  # noqa: E731
                send_flood = lambda: flood.put_frame("bench", image)  # noqa: E731
            else:
                # bare-fresh: what a bare zenoh-python user does with a new camera frame (its raw pixels
                # as fresh bytes, a camera never sends the same buffer twice); bare-cached: one ready
                # buffer sent again and again, the floor of what zenoh-python can do.
                cached = image.tobytes()
                payload = (lambda: cached) if mode == "bare-cached" else image.tobytes
                zping = bus.session.declare_publisher(PING, express=True)
                zflood = bus.session.declare_publisher(FLOOD)
                bus.session.declare_subscriber(PONG, lambda s: (s.payload.to_bytes(), got.set()))
                send_ping = lambda: zping.put(payload())  # noqa: E731
                send_flood = lambda: zflood.put(payload())  # noqa: E731
            # The peers link up in their own time (seconds on a loaded machine): ping until the echo answers
            # once, then time the round trips.
            deadline = time.monotonic() + LINK_TIMEOUT_S
            while True:
                got.clear()
                send_ping()
                if got.wait(0.5):
                    break
                if time.monotonic() > deadline:
                    raise RuntimeError(f"echo did not answer within {LINK_TIMEOUT_S:.0f} s of starting")
            rtts = []
            for i in range(n_rtt + 5):
                got.clear()
                t0 = time.perf_counter()
                send_ping()
                if not got.wait(ANSWER_TIMEOUT_S):
                    raise RuntimeError(f"echo linked up but did not answer ping {i} within {ANSWER_TIMEOUT_S:.0f} s")
                if i >= 5:  # warm-up
                    rtts.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            for _ in range(n_flood):
                send_flood()
            time.sleep(0.5)
            reply = next(iter(bus.session.get(COUNT, timeout=ANSWER_TIMEOUT_S)), None)
            if reply is None or reply.ok is None:
                raise RuntimeError(f"echo did not report its count within {ANSWER_TIMEOUT_S:.0f} s")
            counted = json.loads(reply.ok.payload.to_bytes())
        span = max(counted["last"] - counted["first"], 1e-9)
        return {
            "rtt_median_ms": float(np.median(rtts) * 1e3),
            "rtt_p99_ms": float(np.percentile(rtts, 99) * 1e3),
            "throughput_fps": counted["n"] / span if counted["n"] > 1 else 0.0,
            "delivered": counted["n"],
        }
    finally:
        echo.stdin.close()
        echo.wait(10)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--size", type=int, default=1_000_000, help="frame payload in bytes (default 1 MB)")
    parser.add_argument("--round-trips", type=int, default=300)
    parser.add_argument("--flood", type=int, default=1000, help="frames sent back to back for throughput")
    parser.add_argument("--port", type=int, default=17611)
    parser.add_argument("--json", type=str, default=None, help="also write the figures to this file")


def run(args: argparse.Namespace) -> int:
    image = _image(args.size)
    runs = {mode: _measure(args.port + i, mode, image, args.round_trips, args.flood)
            for i, mode in enumerate(("bare-fresh", "bare-cached", "ours"))}
    ours = runs["ours"]
    print(f"frame {image.nbytes / 1e6:.2f} MB, {args.round_trips} round trips, {args.flood} flood frames, 2 processes on loopback")
    print("bare-fresh: a new frame's raw pixels as fresh bytes (image.tobytes()), echoed as received;")
    print("bare-cached: one ready buffer sent again and again (zenoh-python's floor, no new frame ever);")
    print("eyehand: Frame messages through our codec and bus helpers (encode from a memoryview, validate at every hop)")
    print(f"{'':14}{'bare-fresh':>12}{'bare-cached':>12}{'eyehand':>10}{'vs fresh':>10}{'vs cached':>10}  target")
    ratios = {}
    for label, key, fmt, target in (("rtt median ms", "rtt_median_ms", ".3f", "<= 1.3"), ("rtt p99 ms", "rtt_p99_ms", ".3f", ""),
                                    ("frames/s", "throughput_fps", ".0f", ">= 0.8")):
        rf = ours[key] / max(runs["bare-fresh"][key], 1e-9)
        rc = ours[key] / max(runs["bare-cached"][key], 1e-9)
        ratios[key] = {"vs_fresh": rf, "vs_cached": rc}
        print(f"{label:14}{runs['bare-fresh'][key]:>12{fmt}}{runs['bare-cached'][key]:>12{fmt}}{ours[key]:>10{fmt}}{rf:>10.2f}{rc:>10.2f}  {target}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({**runs, "ratios": ratios}, fh, indent=2)
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--echo", choices=["ours", "bare-fresh", "bare-cached"])
    p.add_argument("--port", type=int)
    a, _ = p.parse_known_args()
    if a.echo:
        echo_main(a.port, a.echo)
