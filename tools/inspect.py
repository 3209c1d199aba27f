"""`eyehand inspect MODEL --task T`: the paper's Fig. 2B for a model; `--field`: where its optimum lies.

From a start place (a seeded robot start pose), the robot-carried object makes a small move in
each of N directions (solved by inverse kinematics); the reward of each move colours a point
on a sphere, the direction to the goal is marked. A useful task function is high around the
goal direction. Printed beside it: the best direction's angle to the goal, and the reward of
moves toward the goal, along the camera ray and away.

With ``--field`` (one model per camera, e.g. main and left) it draws the field check of
tools.train.field instead: the summed reward of the object at each place of a grid around the
goal, in two slices, with the goal and the maximum marked.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")


def sphere_directions(n: int) -> np.ndarray:
    """n roughly uniform unit vectors (Fibonacci sphere)."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)


def probe_directions(runner, task: str, robot: str, seed: int, step_m: float, n: int) -> dict:
    from services.scene import CAMERAS, Renderer, SceneSpec, World

    spec = SceneSpec(robot=robot, task=task, seed=seed)
    world = World(spec)
    renderer = Renderer(spec)
    q0 = world.q.copy()
    p0, goal = world.object_pos, world.goal_pos
    flags = runner.settings.render_flags  # the frames the model's camera sends
    a = renderer.render(world.snapshot(), **flags)
    dirs = sphere_directions(n)
    rewards = np.full(n, np.nan)
    for k, d in enumerate(dirs):
        try:
            world.teleport(world.solve_ik(p0 + step_m * d, q0=q0))
        except Exception:  # unreachable direction: leave it out
            continue
        rewards[k] = float(runner.reward(a, renderer.render(world.snapshot(), **flags)).mean())
    to_goal = (goal - p0) / np.linalg.norm(goal - p0)
    cam = CAMERAS["main"]
    ray = np.asarray(cam.pos) - p0
    ray /= np.linalg.norm(ray)
    best = dirs[int(np.nanargmax(rewards))]
    renderer.close()
    return {"dirs": dirs, "rewards": rewards, "to_goal": to_goal, "ray": ray,
            "best_angle_deg": float(np.degrees(np.arccos(np.clip(best @ to_goal, -1, 1)))),
            "corr_with_goal": float(np.corrcoef(rewards[~np.isnan(rewards)], (dirs @ to_goal)[~np.isnan(rewards)])[0, 1]),
            "start_error_m": float(np.linalg.norm(goal - p0))}


def plot(result: dict, out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d, r = result["dirs"], result["rewards"]
    fig = plt.figure(figsize=(6, 5.5))
    ax = fig.add_subplot(111, projection="3d")
    sc = ax.scatter(d[:, 0], d[:, 1], d[:, 2], c=r, cmap="coolwarm", vmin=-1, vmax=1, s=60)
    g = result["to_goal"] * 1.25
    ax.scatter([g[0]], [g[1]], [g[2]], c="red", s=160, marker="*", label="goal direction")
    ax.scatter([0], [0], [0], c="green", s=40, label="start")
    ax.set(xlabel="x", ylabel="y", zlabel="z", title=title)
    ax.legend(loc="lower left", fontsize=8)
    fig.colorbar(sc, ax=ax, shrink=0.6, label="mean reward of a small move")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", type=Path, help="task-function model (.safetensors)")
    parser.add_argument("more", type=Path, nargs="*", metavar="MODEL",
                        help="--field: the other cameras' models (each model's camera is named in its sidecar)")
    parser.add_argument("--field", action="store_true",
                        help="draw the field check: summed reward of the object on a grid of places around the goal")
    parser.add_argument("--cameras", default=None,
                        help="--field: comma-separated camera of each model, in order (default: from the sidecars)")
    parser.add_argument("--grid", type=int, default=9, help="--field: places per axis in x and y (default 9)")
    parser.add_argument("--half", type=float, default=0.06, help="--field: half side of the grid in metres")
    parser.add_argument("--task", default=None, help="task (default: the model's)")
    parser.add_argument("--robot", default="arm6")
    parser.add_argument("--seed", type=int, default=0, help="start place: the robot's seeded start pose")
    parser.add_argument("--step", type=float, default=0.015, help="move length in metres")
    parser.add_argument("--directions", type=int, default=26)
    parser.add_argument("--out", type=Path, default=None, help="PNG (default: MODEL.inspect-seedS.png)")


def run(args: argparse.Namespace) -> int:
    from services.reward.model import ModelFileError, open_runner

    try:
        runner = open_runner(args.model, device="cpu")
    except ModelFileError as exc:
        print(f"eyehand inspect: {exc}", file=sys.stderr)
        return 2
    task = args.task or runner.metadata.get("task", "stack_blocks")
    if args.field:
        return _run_field(args, runner, task)
    res = probe_directions(runner, task, args.robot, args.seed, args.step, args.directions)
    out = args.out or args.model.with_name(f"{args.model.stem}.inspect-seed{args.seed}.png")
    plot(res, out, f"{task}, seed {args.seed}: reward of {args.step * 100:.1f} cm moves")
    r, d = res["rewards"], res["dirs"]
    along = lambda v: float(np.nanmean(np.where(d @ v > 0.8, r, np.nan)))  # noqa: E731
    print(f"start {res['start_error_m'] * 100:.1f} cm from the goal; best direction {res['best_angle_deg']:.0f} deg off the goal; "
          f"corr(reward, cos to goal) {res['corr_with_goal']:+.2f}")
    print(f"mean reward within 37 deg of: goal {along(res['to_goal']):+.2f} | away {along(-res['to_goal']):+.2f} | "
          f"toward camera {along(res['ray']):+.2f} | away from camera {along(-res['ray']):+.2f}")
    print(f"plot: {out}")
    return 0


def _run_field(args: argparse.Namespace, first, task: str) -> int:
    from services.reward.model import ModelFileError, open_runner
    from tools.train.field import FieldGrid, field_cache_dir, field_check, format_field, plot_field

    paths = [args.model, *args.more]
    try:
        runners = [first] + [open_runner(p, device="cpu") for p in args.more]
    except ModelFileError as exc:
        print(f"eyehand inspect: {exc}", file=sys.stderr)
        return 2
    cams = args.cameras.split(",") if args.cameras else [r.metadata.get("camera") for r in runners]
    if len(cams) != len(runners) or not all(cams) or len(set(cams)) != len(cams):
        print(f"eyehand inspect: need one distinct camera per model, got {cams} for {len(runners)} models: "
              "pass --cameras main,left", file=sys.stderr)
        return 2
    if not 3 <= args.grid <= 31:
        print(f"eyehand inspect: --grid {args.grid} is out of range: use 3..31", file=sys.stderr)
        return 2
    grid = FieldGrid(half_m=args.half, points=args.grid)
    res = field_check(dict(zip(cams, runners, strict=True)), task, robot=args.robot, grid=grid, keep_grid=True,
                      cache_dir=field_cache_dir())
    out = args.out or paths[0].with_name(f"{paths[0].stem}.field.png")
    plot_field(res, out, f"{task}, {'+'.join(cams)}: " + format_field(res).split(": ", 1)[1])
    print(format_field(res))
    print(f"plot: {out}")
    return 0
