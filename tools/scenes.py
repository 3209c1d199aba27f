"""`eyehand scenes snapshot --out DIR`: a PNG of every task under every variation (main and side
camera side by side, with object and goal marked and the workspace crop drawn), plus grid.png,
so the scenes can be checked by eye."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    s = sub.add_parser("snapshot", help="PNG per task x variation (main | side)", description=__doc__)
    s.add_argument("--out", required=True, type=Path, help="output folder")
    s.add_argument("--robot", default="arm6", help="robot name or MJCF path")
    s.add_argument("--tasks", default="all", help="comma-separated tasks or 'all'")
    s.add_argument("--variations", default="all", help="comma-separated variations, 'none' for the plain scene, or 'all'")
    s.add_argument("--seed", type=int, default=0, help="start pose seed")
    s.add_argument("--size", type=int, default=580, help="square image size per camera")
    s.add_argument("--no-marks", action="store_true", help="do not draw object/goal dots and the workspace box")
    s.add_argument("--shadows", action="store_true", help="render shadows")
    s.set_defaults(func=_snapshot)


def _pick(arg: str, allowed: list[str], what: str) -> list[str]:
    if arg == "all":
        return allowed
    names = [a.strip() for a in arg.split(",") if a.strip()]
    bad = [n for n in names if n not in allowed]
    if bad:
        raise ValueError(f"unknown {what} {bad}; allowed: {allowed}")
    return names


def _snapshot(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np
    from tqdm import tqdm

    from services.scene import TASKS, VARIATIONS, Renderer, SceneSpec, UnsupportedTask, World
    from services.scene.cameras import CAMERAS, project

    try:
        tasks = _pick(args.tasks, list(TASKS), "tasks")
        variations = _pick(args.variations, ["none", *VARIATIONS], "variations")
        SceneSpec(robot=args.robot)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for task in tqdm(tasks, desc="tasks", file=sys.stderr):
        row = []
        for var in variations:
            spec = SceneSpec(robot=args.robot, task=task, variation=None if var == "none" else var, seed=args.seed)
            try:
                world = World(spec)
            except UnsupportedTask as exc:
                print(f"skip {task}/{var}: {exc}", file=sys.stderr)
                continue
            snap = world.snapshot()
            with Renderer(spec, args.size, args.size, shadows=args.shadows) as r:
                imgs = []
                for cam in ("main", "side"):
                    img = np.ascontiguousarray(r.render(snap, cam))
                    if not args.no_marks:
                        o = project(CAMERAS[cam], world.object_pos, args.size, args.size)
                        g = project(CAMERAS[cam], world.goal_pos, args.size, args.size)
                        cv2.circle(img, (int(o[0]), int(o[1])), 4, (0, 255, 0), -1)
                        cv2.circle(img, (int(g[0]), int(g[1])), 4, (255, 0, 255), -1)
                        u0, v0, u1, v1 = world.workspace_box(cam, args.size)
                        cv2.rectangle(img, (u0, v0), (u1, v1), (255, 255, 0), 1)
                    cv2.putText(img, f"{task} / {var} / {cam}", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55,
                                (255, 255, 255), 2, cv2.LINE_AA)
                    imgs.append(img)
            pair = np.hstack(imgs)
            cv2.imwrite(str(args.out / f"{task}__{var}.png"), cv2.cvtColor(pair, cv2.COLOR_RGB2BGR))
            row.append(cv2.resize(imgs[0], (240, 240), interpolation=cv2.INTER_AREA))
        if row:
            rows.append(np.hstack(row + [np.zeros_like(row[0])] * (len(variations) - len(row))))
    if rows:
        cv2.imwrite(str(args.out / "grid.png"), cv2.cvtColor(np.vstack(rows), cv2.COLOR_RGB2BGR))
    print(f"wrote {args.out}")
    return 0


def run(args: argparse.Namespace) -> int:
    return int(args.func(args))


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="eyehand scenes", description=__doc__)
    add_arguments(p)
    sys.exit(run(p.parse_args()))
