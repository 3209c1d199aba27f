"""`eyehand bench bus`: 1 MB frames through our codec and bus helpers vs bare zenoh-python.

Two OS processes on a private loopback port: this one sends, an echo process sends back.
Targets (issue 17): our round trip at most 1.3x bare zenoh from a shared-memory buffer (bare-shm, the
floor on one host), our throughput at least 0.8x its.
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
from services.bus.shm import POOL_BYTES

PING, PONG, FLOOD, COUNT = "bench/ping", "bench/pong", "bench/flood", "bench/count"
MODES = ("bare-fresh", "bare-cached", "bare-shm", "ours")
LINK_TIMEOUT_S = 20.0
ANSWER_TIMEOUT_S = 10.0


def _image(nbytes: int) -> np.ndarray:
    side = int((nbytes / 3) ** 0.5)
    return np.random.default_rng(0).integers(0, 256, (side, side, 3), dtype=np.uint8)


def _shm_sender(zpub: zenoh.Publisher):
    """bare-shm: every put from a fresh buffer of a shared-memory pool the size of ours, the freed buffers
    collected first as ours does (hot in cache), else waiting for one as zenoh's example does; the bytes written in."""
    provider = zenoh.shm.ShmProvider.default_backend(POOL_BYTES)
    policy = zenoh.shm.BlockOn(zenoh.shm.GarbageCollect())

    def put(data: bytes) -> None:
        provider.garbage_collect()
        buf = provider.alloc(len(data), policy)
        buf[:] = data
        zpub.put(buf)

    return put


def echo_main(port: int, mode: str, shm: bool = True) -> None:
    """The far end: echo pings, count floods, reply to count queries."""
    settings = BusSettings.loopback(port, shm=shm)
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
        send = _shm_sender(zpong) if mode == "bare-shm" else zpong.put
        session.declare_subscriber(PING, lambda s: send(s.payload.to_bytes()))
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


def _measure(port: int, mode: str, image: np.ndarray, n_rtt: int, n_flood: int, shm: bool = True) -> dict:
    """`shm` False: no shared memory on either side (our --no-shm; the bare modes always have it)."""
    shm = shm or mode != "ours"
    echo = subprocess.Popen(
        [sys.executable, "-m", "tools.bench_bus", "--echo", mode, "--port", str(port), *([] if shm else ["--no-shm"])],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=os.environ.copy(),
    )
    try:
        assert echo.stdout.readline().strip() == "ready"
        got = threading.Event()
        with Bus(BusSettings.loopback(port, shm=shm), service="bench") as bus:
            if mode == "ours":
                ping = bus.publisher(PING, express=True)
                flood = bus.publisher(FLOOD)
                bus.subscribe(PONG, Frame, lambda f, _k: got.set())
                send_ping = lambda: ping.put_frame("bench", image)  # noqa: E731
                send_flood = lambda: flood.put_frame("bench", image)  # noqa: E731
            else:
                # bare-fresh: what a bare zenoh-python user does with a new camera frame (its raw pixels
                # as fresh bytes, a camera never sends the same buffer twice); bare-cached: one ready
                # buffer sent again and again, the floor of what zenoh-python can do with bytes;
                # bare-shm: that ready buffer written into a shared-memory buffer, the floor on one host.
                cached = image.tobytes()
                payload = image.tobytes if mode == "bare-fresh" else (lambda: cached)
                zping = bus.session.declare_publisher(PING, express=True)
                zflood = bus.session.declare_publisher(FLOOD)
                put_ping, put_flood = ((_shm_sender(zping), _shm_sender(zflood)) if mode == "bare-shm"
                                       else (zping.put, zflood.put))
                bus.session.declare_subscriber(PONG, lambda s: (s.payload.to_bytes(), got.set()))
                send_ping = lambda: put_ping(payload())  # noqa: E731
                send_flood = lambda: put_flood(payload())  # noqa: E731
            # The peers link up in their own time (seconds on a loaded machine): ping until the echo answers
            # once, then time the round trips.
            deadline = time.monotonic() + LINK_TIMEOUT_S
            while True:
                got.clear()
                send_ping()
                if got.wait(0.5):
                    break
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{mode}: echo did not answer within {LINK_TIMEOUT_S:.0f} s of starting")
            rtts = []
            for i in range(n_rtt + 5):
                got.clear()
                t0 = time.perf_counter()
                send_ping()
                if not got.wait(ANSWER_TIMEOUT_S):
                    raise RuntimeError(f"{mode}: echo linked up but did not answer ping {i} within {ANSWER_TIMEOUT_S:.0f} s")
                if i >= 5:  # warm-up
                    rtts.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            for _ in range(n_flood):
                send_flood()
            time.sleep(0.5)
            reply = next(iter(bus.session.get(COUNT, timeout=ANSWER_TIMEOUT_S)), None)
            if reply is None or reply.ok is None:
                raise RuntimeError(f"{mode}: echo did not report its count within {ANSWER_TIMEOUT_S:.0f} s")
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
    parser.add_argument("--no-shm", dest="shm", action="store_false",
                        help="the eyehand column without shared memory (the bus flag --no-shm), to see what it buys")


def run(args: argparse.Namespace) -> int:
    image = _image(args.size)
    runs = {mode: _measure(args.port + i, mode, image, args.round_trips, args.flood, args.shm) for i, mode in enumerate(MODES)}
    ours = runs["ours"]
    print(f"frame {image.nbytes / 1e6:.2f} MB, {args.round_trips} round trips, {args.flood} flood frames, 2 processes on loopback")
    print("bare-fresh: a new frame's raw pixels as fresh bytes (image.tobytes()), echoed as received;")
    print("bare-cached: one ready buffer sent again and again (zenoh-python's floor with bytes, no new frame ever);")
    print("  (zenoh copies bytes puts this large into shared memory of its own on a same-host link)")
    print("bare-shm: that ready buffer written into a fresh shared-memory buffer each time, the echo reading each")
    print("  frame out and writing it into one of its own (the floor on one host: the target is against it);")
    print("eyehand: Frame messages through our codec and bus helpers, validated at every hop, "
          + ("frames from shared memory" if args.shm else "no shared memory (--no-shm)"))
    print(f"{'':14}{'bare-fresh':>12}{'bare-cached':>12}{'bare-shm':>10}{'eyehand':>10}"
          f"{'vs fresh':>10}{'vs cached':>10}{'vs shm':>8}  target vs shm")
    ratios = {}
    for label, key, fmt, target in (("rtt median ms", "rtt_median_ms", ".3f", "<= 1.3"), ("rtt p99 ms", "rtt_p99_ms", ".3f", ""),
                                    ("frames/s", "throughput_fps", ".0f", ">= 0.8")):
        rf, rc, rs = (ours[key] / max(runs[mode][key], 1e-9) for mode in MODES[:3])
        ratios[key] = {"vs_fresh": rf, "vs_cached": rc, "vs_shm": rs}
        print(f"{label:14}{runs['bare-fresh'][key]:>12{fmt}}{runs['bare-cached'][key]:>12{fmt}}{runs['bare-shm'][key]:>10{fmt}}"
              f"{ours[key]:>10{fmt}}{rf:>10.2f}{rc:>10.2f}{rs:>8.2f}  {target}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({**runs, "ratios": ratios}, fh, indent=2)
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--echo", choices=MODES)
    p.add_argument("--port", type=int)
    p.add_argument("--no-shm", dest="shm", action="store_false")
    a, _ = p.parse_known_args()
    if a.echo:
        echo_main(a.port, a.echo, a.shm)
