"""Record a live camera key to a video file (e.g. a real webcam demonstration for `eyehand train`).

  eyehand demos record --camera eyehand/default/camera/main/frame --out demo.mp4 [--duration 10]
"""

from __future__ import annotations

import argparse
import queue
import sys
import time
from pathlib import Path

import cv2

from schemas import Frame
from services.bus import Bus, add_bus_arguments, bus_settings_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--camera", required=True, metavar="KEY", help="camera frame key, e.g. eyehand/default/camera/main/frame")
    parser.add_argument("--out", type=Path, required=True, help="video file (.mp4: mp4v, .avi: MJPG)")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: Ctrl-C)")
    parser.add_argument("--frames", type=int, default=None, help="stop after this many frames")
    parser.add_argument("--fps", type=float, default=30.0, help="frame rate written into the file")
    parser.add_argument("--wait", type=float, default=10.0, help="give up if no frame arrives within this many seconds")
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    if args.out.suffix.lower() not in (".mp4", ".avi"):
        print(f"--out {args.out}: use a .mp4 or .avi file", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    frames: queue.Queue[Frame] = queue.Queue(maxsize=300)
    writer = None
    written = 0
    with Bus(bus_settings_from_args(args), service="recorder") as bus:
        bus.subscribe(args.camera, Frame, lambda f, _k: frames.put(f) if not frames.full() else None)
        print(f"recording {args.camera} -> {args.out}", file=sys.stderr, flush=True)
        start = time.monotonic()
        deadline = start + args.wait
        try:
            while True:
                if args.duration is not None and time.monotonic() - start > args.duration:
                    break
                if args.frames is not None and written >= args.frames:
                    break
                try:
                    f = frames.get(timeout=0.2)
                except queue.Empty:
                    if writer is None and time.monotonic() > deadline:
                        print(f"no frame on {args.camera} within {args.wait:.0f} s (is a camera running?)", file=sys.stderr)
                        return 1
                    continue
                img = f.image()
                if writer is None:
                    fourcc = cv2.VideoWriter_fourcc(*("mp4v" if args.out.suffix.lower() == ".mp4" else "MJPG"))
                    writer = cv2.VideoWriter(str(args.out), fourcc, args.fps, (f.width, f.height))
                    start = time.monotonic()
                bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if f.channels == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
                writer.write(bgr)
                written += 1
        except KeyboardInterrupt:
            pass
        finally:
            if writer is not None:
                writer.release()
    print(f"wrote {written} frames to {args.out}")
    return 0
