"""`eyehand demos`: render demonstration videos of a task and look at them.

  eyehand demos generate --task stack_blocks --count 11 --out runs/demos/stack [--carrier gripper-tool]
  eyehand demos sheet runs/demos/stack/demo_000.mp4 [--out sheet.png]
  eyehand demos record ...   (when tools/demos_record.py exists: add_arguments(parser), run(args))
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from services.scene.cameras import CAMERAS
    from services.scene.robots import ROBOTS
    from services.scene.tasks import TASKS
    from services.scene.variations import VARIATIONS

    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    g = sub.add_parser("generate", help="render human demonstrations (mp4 + JSON ground truth per demo)",
                       description="A hand (or a hand-held copy of the robot's gripper) carries the task object "
                       "from random starts to the goal with minimum-jerk speed, hesitations and tremor; the robot "
                       "is removed. Writes demo_XXX.mp4 and demo_XXX.json (per-frame object position, pixel and "
                       "3D error to the goal, progress).")
    g.add_argument("--task", required=True, choices=sorted(TASKS), help="task scene")
    g.add_argument("--count", type=int, default=11, help="number of demonstrations (paper: 11)")
    g.add_argument("--out", required=True, type=Path, help="output folder")
    g.add_argument("--seed", type=int, default=0, help="seed of starts, motions and hand looks")
    g.add_argument("--carrier", choices=["hand", "gripper-tool"], default="hand",
                   help="bare hand, or a hand holding a copy of the robot's gripper (closes the embodiment gap)")
    g.add_argument("--hand-appearance", choices=["fixed", "varied"], default="varied",
                   help="varied: skin colour, brightness, hand size, finger length and spread change per demo")
    g.add_argument("--robot", default="arm6", help=f"whose gripper the tool copies: {sorted(ROBOTS)} or an MJCF path")
    g.add_argument("--cameras", default="main",
                   help=f"comma-separated cameras from {sorted(CAMERAS)}; the first writes demo_XXX.mp4, "
                   "others demo_XXX_<cam>.mp4")
    g.add_argument("--variation", default=None, choices=sorted(VARIATIONS), help="scene variation (default none)")
    g.add_argument("--fps", type=int, default=30, help="frames per second")
    g.add_argument("--size", type=int, default=580, help="square image size in pixels (16-1280)")
    g.add_argument("--max-frames", type=int, default=150, help="frames per demo at most (60-150 typical)")
    g.add_argument("--shadows", action="store_true", help="render shadows (about 3x slower; match the camera)")
    g.add_argument("--codec", choices=["mp4", "lossless"], default="mp4",
                   help="mp4 (mp4v, small) or lossless (FFV1 .avi: no codec noise in frame differences)")
    g.add_argument("--hide-carrier", action="store_true",
                   help="paint the hand (or tool) gray in every frame, from the renderer's segmentation; train on "
                        "such demos and the task function sees no carrier, which the sim camera's --hide-carrier "
                        "matches for the robot (works for objects and targets of any colour, e.g. plug_in's white socket)")
    g.add_argument("--hide-scene", action="store_true",
                   help="paint everything but the task's object and target gray (the hand too), from the renderer's "
                        "segmentation: object-centred input for any colours, which the sim camera's --hide-scene "
                        "matches; train then allows the goal peak's and away negatives' moved copies")
    g.add_argument("--jobs", type=int, default=0, metavar="N",
                   help="render N demos at once, one process each (default 0: one per CPU core); the videos are "
                        "the same for any N")
    g.set_defaults(func=_generate)

    s = sub.add_parser("sheet", help="contact-sheet PNG of a video", description="Write a grid of evenly spaced "
                       "frames of a video (with frame numbers) so a person can check a demo at a glance.")
    s.add_argument("file", type=Path, help="video file")
    s.add_argument("--out", type=Path, default=None, help="PNG path (default: next to the video, .png)")
    s.add_argument("--frames", type=int, default=12, help="number of frames on the sheet")
    s.add_argument("--cols", type=int, default=4, help="columns")
    s.set_defaults(func=_sheet)

    # `demos record` needs the bus, so it lives in its own module; wired here when present
    import importlib.util

    if importlib.util.find_spec("tools.demos_record") is not None:
        import importlib

        rec_mod = importlib.import_module("tools.demos_record")
        rec = sub.add_parser("record", help="record a live camera key to a video",
                             description=(rec_mod.__doc__ or "").strip() or None)
        rec_mod.add_arguments(rec)
        rec.set_defaults(func=rec_mod.run)


def _generate(args: argparse.Namespace) -> int:
    from services.scene.demos import generate_demos

    if args.count < 1:
        print(f"--count {args.count}: must be at least 1", file=sys.stderr)
        return 2
    if args.jobs < 0:
        print(f"--jobs {args.jobs}: must be 0 (one per core) or more", file=sys.stderr)
        return 2
    cams = [c.strip() for c in args.cameras.split(",") if c.strip()]
    try:
        paths = generate_demos(args.task, args.count, args.out, seed=args.seed, carrier=args.carrier, codec=args.codec,
                               hand_appearance=args.hand_appearance, robot=args.robot, camera=cams, fps=args.fps,
                               size=args.size, variation=args.variation, shadows=args.shadows,
                               max_frames=args.max_frames, hide_carrier=args.hide_carrier,
                               hide_scene=args.hide_scene, jobs=args.jobs or os.cpu_count() or 1)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {len(paths)} demos to {args.out}")
    return 0


def _sheet(args: argparse.Namespace) -> int:
    from services.scene.demos import contact_sheet

    if not args.file.is_file():
        print(f"error: {args.file} does not exist", file=sys.stderr)
        return 2
    out = args.out or args.file.with_suffix(".png")
    try:
        contact_sheet(args.file, out, n=args.frames, cols=args.cols)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(out)
    return 0


def run(args: argparse.Namespace) -> int:
    return int(args.func(args))


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="eyehand demos", description=__doc__)
    add_arguments(p)
    sys.exit(run(p.parse_args()))
