"""`eyehand replay run.mcap [--rate R] [--rig NEWRIG]`: publish a recording back onto the bus.

Payloads go out byte for byte as recorded, each on its original key (or the same key under
another rig with --rig), with the recorded receive-time spacing divided by --rate
(--rate 0: as fast as the bus takes them). Publishers block rather than drop, so every
recorded message is delivered to whoever subscribes. A recording of the foxglove profile
(JSON, RawImage) is converted back to the bus's msgpack messages as it is read.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from tqdm import tqdm

from services.bus import Bus, add_bus_arguments, bus_settings_from_args
from services.runtime import stop_on_signals
from tools.mcap_io import Recorded, RecordingError, read_messages, rename_rig, summarize

log = logging.getLogger("eyehand.replay")


@dataclass
class ReplayStats:
    sent: int = 0
    per_key: dict[str, int] = field(default_factory=dict)
    max_late: float = 0.0  # worst delay behind schedule, seconds
    elapsed: float = 0.0


def replay_messages(messages: Iterable[Recorded], publish: Callable[[str, bytes], None], *, rate: float,
                    stop: threading.Event | None = None, clock: Callable[[], float] = time.monotonic,
                    sleep: Callable[[float], None] = time.sleep) -> ReplayStats:
    """Publish in log-time order, message i at start + (log_i - log_0) / rate (rate 0: no waiting)."""
    stats = ReplayStats()
    start = clock()
    first: int | None = None
    for msg in messages:
        if stop is not None and stop.is_set():
            break
        if first is None:
            first = msg.log_time
        if rate > 0:
            due = start + (msg.log_time - first) / 1e9 / rate
            wait = due - clock()
            if wait > 0:
                sleep(wait)
            stats.max_late = max(stats.max_late, clock() - due)
        publish(msg.key, msg.payload)
        stats.sent += 1
        stats.per_key[msg.key] = stats.per_key.get(msg.key, 0) + 1
    stats.elapsed = clock() - start
    return stats


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[0]
    parser.add_argument("recording", type=Path, help="an MCAP file from `eyehand record`")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="playback speed: 1 original timing, 2 twice as fast, 0 as fast as possible (default 1)")
    parser.add_argument("--keys", default="**", metavar="KEYEXPR", help="replay only keys matching this (default: all)")
    parser.add_argument("--wait", type=float, default=2.0, metavar="S",
                        help="wait up to S seconds for a subscriber before starting (default: %(default)s)")
    add_bus_arguments(parser)
    # --rig (from the bus options) means "move the recording to this rig"; unset keeps the recorded keys.
    parser.set_defaults(rig=None)
    for action in parser._actions:
        if action.dest == "rig":
            action.help = "move the recording to this rig: eyehand/<recorded rig>/... becomes eyehand/RIG/... (default: keep)"


def run(args: argparse.Namespace) -> int:
    if not 0 <= args.rate <= 1000:
        print(f"eyehand replay: --rate {args.rate} is out of range 0..1000", file=sys.stderr)
        return 2
    if not 0 <= args.wait <= 600:
        print(f"eyehand replay: --wait {args.wait} is out of range 0..600", file=sys.stderr)
        return 2
    try:
        summary = summarize(args.recording)
        selector = zenoh.KeyExpr(args.keys)
        bus_args = argparse.Namespace(**{**vars(args), "rig": args.rig or "default"})
        settings = bus_settings_from_args(bus_args)
    except (RecordingError, ValueError, zenoh.ZError) as exc:
        print(f"eyehand replay: {exc}", file=sys.stderr)
        return 2
    topics = [k for k in summary.topics if selector.intersects(zenoh.KeyExpr(k))]
    if not topics:
        print(f"eyehand replay: no key of {args.recording} matches {args.keys!r}; it has: {', '.join(summary.topics)}",
              file=sys.stderr)
        return 2
    target = {k: rename_rig(k, args.rig) if args.rig else k for k in topics}
    total = sum(summary.topics[k] for k in topics)

    stop = stop_on_signals()
    with Bus(settings, service="replay") as bus:
        pubs = {k: bus.session.declare_publisher(target[k], congestion_control=zenoh.CongestionControl.BLOCK)
                for k in topics}
        try:
            end = time.monotonic() + args.wait
            while time.monotonic() < end and not stop.is_set():
                if any(p.matching_status.matching for p in pubs.values()):
                    break
                time.sleep(0.02)
            else:
                if not stop.is_set():
                    log.warning("no subscriber for the recorded keys after %.1f s: replaying anyway", args.wait)
            log.info("replaying %d messages on %d keys (%.1f s recorded) at rate %g", total, len(topics),
                     summary.duration, args.rate)
            bar = tqdm(total=total, desc="replay", unit="msg", file=sys.stderr, disable=None)

            def publish(key: str, payload: bytes) -> None:
                pubs[key].put(payload)
                bar.update(1)

            wanted = (m for m in read_messages(args.recording) if m.key in pubs)
            try:
                stats = replay_messages(wanted, publish, rate=args.rate, stop=stop)
            except RecordingError as exc:
                print(f"eyehand replay: {exc}", file=sys.stderr)
                return 2
            finally:
                bar.close()
        finally:
            for p in pubs.values():
                p.undeclare()
    moved = f" into rig {args.rig}" if args.rig else ""
    profile = summary.metadata.get("profile", "lossless")
    converted = f" ({profile} profile, converted back to msgpack)" if profile != "lossless" else ""
    print(f"replayed {stats.sent} of {total} messages{moved}{converted} in {stats.elapsed:.2f} s "
          f"(recorded {summary.duration:.2f} s, rate {args.rate:g}); worst lateness {stats.max_late * 1e3:.1f} ms")
    return 130 if stop.is_set() else 0


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="eyehand replay")
    add_arguments(_p)
    raise SystemExit(run(_p.parse_args()))
