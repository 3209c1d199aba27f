"""`eyehand record [KEYEXPR] -o run.mcap [--duration S] [--profile foxglove]`: record bus payloads to an MCAP file.

One channel per key, each with its JSON Schema; log time = receive time, publish time = the
message's stamp_ns (tools.mcap_io). Profile "lossless" (the default) keeps the payloads exactly
as received (msgpack); "foxglove" writes frames as foxglove.RawImage and the other messages as
JSON, which Foxglove shows (tools.foxglove); `eyehand export` converts a file between the two.
Stops after --duration seconds, --max-messages messages, or on Ctrl-C/SIGTERM, and always
finishes the file (an MCAP without its summary is still readable by `mcap recover`).
"""

from __future__ import annotations

import argparse
import logging
import queue
import socket
import sys
import time
from pathlib import Path

from tqdm import tqdm

from schemas import keys
from schemas.codec import now_ns
from services.bus import Bus, add_bus_arguments, bus_settings_from_args
from services.runtime import stop_on_signals
from tools.mcap_io import COMPRESSION, PROFILES, McapRecorder

log = logging.getLogger("eyehand.record")
QUEUE_DEPTH = 4096  # samples waiting for the writer; at 30 frames/s about two minutes of slack


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[0]
    parser.add_argument("keyexpr", nargs="?", default=None,
                        help="Zenoh key expression to record, e.g. 'eyehand/default/**' (default: everything of --rig)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="MCAP file to write (e.g. run.mcap)")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    parser.add_argument("--max-messages", type=int, default=None, metavar="N", help="stop after N messages")
    parser.add_argument("--compression", choices=list(COMPRESSION), default="zstd",
                        help="chunk compression (default: %(default)s; lz4 is lighter on the CPU)")
    add_profile_argument(parser, default="lossless")
    add_bus_arguments(parser)


def add_profile_argument(parser: argparse.ArgumentParser, *, default: str) -> None:
    parser.add_argument("--profile", choices=PROFILES, default=default,
                        help="lossless: msgpack payloads as on the bus; foxglove: frames as foxglove.RawImage and the "
                             "other messages as JSON, for Foxglove and other MCAP viewers (more CPU and bytes per "
                             "frame; replay converts it back) (default: %(default)s)")


def run(args: argparse.Namespace) -> int:
    if args.duration is not None and not 0 < args.duration <= 7 * 86400:
        print(f"eyehand record: --duration {args.duration} is out of range (0, 604800] seconds", file=sys.stderr)
        return 2
    if args.max_messages is not None and args.max_messages < 1:
        print(f"eyehand record: --max-messages {args.max_messages} must be at least 1", file=sys.stderr)
        return 2
    try:
        settings = bus_settings_from_args(args)
    except ValueError as exc:
        print(f"eyehand record: {exc}", file=sys.stderr)
        return 2
    keyexpr = args.keyexpr or keys.everything(settings.rig)
    if args.output.parent and not args.output.parent.exists():
        args.output.parent.mkdir(parents=True)

    stop = stop_on_signals()
    samples: queue.Queue = queue.Queue(QUEUE_DEPTH)
    dropped = 0

    def on_sample(key: str, payload: bytes) -> None:
        nonlocal dropped
        # Zenoh's thread only stamps and queues: disk and compression happen in the writer below.
        try:
            samples.put_nowait((key, payload, now_ns()))
        except queue.Full:
            dropped += 1

    started_ns = now_ns()
    meta = {"keyexpr": keyexpr, "rig": settings.rig, "host": socket.gethostname(), "started_ns": str(started_ns)}
    recorder = McapRecorder(args.output, compression=args.compression, metadata=meta, profile=args.profile)
    bar = tqdm(desc=f"recording {keyexpr}", unit="msg", file=sys.stderr, disable=None)
    t0 = time.monotonic()
    try:
        with Bus(settings, service="record") as bus:
            bus.subscribe_raw(keyexpr, on_sample)
            log.info("recording %s to %s", keyexpr, args.output)
            while not stop.is_set():
                if args.duration is not None and time.monotonic() - t0 >= args.duration:
                    break
                if args.max_messages is not None and recorder.total() >= args.max_messages:
                    break
                try:
                    key, payload, t = samples.get(timeout=0.05)
                except queue.Empty:
                    continue
                recorder.add(key, payload, t)
                bar.update(1)
        # The session is closed: nothing new arrives; write what is still queued.
        while not samples.empty() and (args.max_messages is None or recorder.total() < args.max_messages):
            key, payload, t = samples.get_nowait()
            recorder.add(key, payload, t)
            bar.update(1)
    finally:
        bar.close()
        recorder.close()
    elapsed = time.monotonic() - t0
    print(f"recorded {recorder.total()} messages on {len(recorder.counts)} keys in {elapsed:.1f} s to {args.output}"
          + (f" ({args.profile} profile)" if args.profile != "lossless" else "")
          + (f"; {dropped} dropped (writer too slow)" if dropped else ""))
    print_written(recorder)
    return 0


def print_written(recorder: McapRecorder) -> None:
    """Per key: type, messages and bytes written; then what the foxglove profile could not convert."""
    for key in sorted(recorder.counts):
        print(f"  {key:<48} {keys.message_type_for(key) or '-':<16} {recorder.counts[key]:>7} msgs "
              f"{recorder.bytes[key] / 1e6:>9.2f} MB")
    if recorder.skipped_count:
        print(f"  left out {recorder.skipped_count} payloads that do not decode as their key's message "
              f"(the {recorder.profile} profile cannot convert them):", file=sys.stderr)
        for key, reason in sorted(recorder.skipped.items()):
            print(f"    {key}: {reason}", file=sys.stderr)


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="eyehand record")
    add_arguments(_p)
    raise SystemExit(run(_p.parse_args()))
