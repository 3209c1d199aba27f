"""`eyehand export IN.mcap OUT.mcap [--profile foxglove]`: write a recording again in another profile.

The same keys, messages and times, converted by the function `eyehand record --profile` uses:
"foxglove" (the default here) for Foxglove and other MCAP viewers, "lossless" back to msgpack
payloads. The eyehand metadata is kept, with the new profile and the file it came from. The output
appears only when it is complete.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tools.mcap_io import COMPRESSION, McapRecorder, RecordingError, read_messages, summarize
from tools.record import add_profile_argument, print_written


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[0]
    parser.add_argument("recording", type=Path, help="an MCAP file from `eyehand record` or `eyehand export`")
    parser.add_argument("output", type=Path, help="MCAP file to write (e.g. run.foxglove.mcap)")
    add_profile_argument(parser, default="foxglove")
    parser.add_argument("--compression", choices=list(COMPRESSION), default="zstd",
                        help="chunk compression (default: %(default)s)")


def export(src: Path, dst: Path, *, profile: str, compression: str = "zstd") -> McapRecorder:
    """Convert `src` into `dst`; RecordingError for a missing or unreadable input or an output onto it."""
    summary = summarize(src)
    if dst.exists() and dst.resolve() == src.resolve():
        raise RecordingError(f"the output {dst} is the recording itself: name another file")
    dst.parent.mkdir(parents=True, exist_ok=True)
    part = dst.with_name(dst.name + ".part")
    meta = {**summary.metadata, "exported_from": src.name}
    try:
        with McapRecorder(part, compression=compression, metadata=meta, profile=profile) as recorder:
            for msg in read_messages(src):
                recorder.add(msg.key, msg.payload, msg.log_time, msg.publish_time)
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    part.replace(dst)
    return recorder


def run(args: argparse.Namespace) -> int:
    try:
        recorder = export(args.recording, args.output, profile=args.profile, compression=args.compression)
    except (RecordingError, OSError) as exc:
        print(f"eyehand export: {exc}", file=sys.stderr)
        return 2
    print(f"exported {recorder.total()} messages on {len(recorder.counts)} keys from {args.recording} to "
          f"{args.output} ({args.profile} profile)")
    print_written(recorder)
    return 0


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="eyehand export")
    add_arguments(_p)
    raise SystemExit(run(_p.parse_args()))
