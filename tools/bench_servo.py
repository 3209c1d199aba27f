"""`eyehand bench servo`: seeded servo trials in-process (tools/eval/simrig.py), engineered and learned side by side.

The same `run_servo` and UVS as the controller service, without the bus: per trial the robot
moves (probes, steps, returns), the J0 robot time, the stop reason, the ground-truth error at the
end and the robot time to success; per controller the median and worst. Every `converged` stop is
checked against the simulator's ground truth (a false one is more than 20 px from the goal).

The engineered goal is taught by showing: the desired features come from a render of the robot
holding the object at the goal (``--goal render``, default) or the feature module's geometric guess
(``--goal guess``, as the controller without --goal-image). Trials of one controller run one
after another on one rig, so a warm-started J0 (``--warm``) comes from the previous trial.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np

from schemas.tasks import SUCCESS_PX  # the paper's criterion (Fig. 4), in the 580x580 main image


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robot", default="arm6")
    parser.add_argument("--task", default="stack_blocks")
    parser.add_argument("--camera", action="append", default=None, help="camera(s); default main and left")
    parser.add_argument("--model", action="append", default=[], metavar="CAM=PATH",
                        help="learned rows: a task-function model per camera (CAM=PATH), or one PATH for all")
    parser.add_argument("--controllers", default="engineered,learned", help="comma list of engineered, learned")
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--seed", type=int, default=300)
    parser.add_argument("--goal", choices=["render", "guess"], default="render", help="engineered desired features")
    parser.add_argument("--warm", action=argparse.BooleanOptionalAction, default=True,
                        help="warm-start J0 from the previous trial (checked by one move)")
    parser.add_argument("--json", type=Path, default=None, help="write every trial's summary here")
    from services.controller.__main__ import add_uvs_arguments

    add_uvs_arguments(parser)


def _models(specs: list[str], cameras: tuple[str, ...]) -> dict:
    from services.reward.model import open_runner

    if len(specs) == 1 and "=" not in specs[0]:
        return {c: open_runner(specs[0], device="cpu") for c in cameras}
    out = {}
    for s in specs:
        cam, _, path = s.partition("=")
        out[cam] = open_runner(path, device="cpu")
    missing = [c for c in cameras if c not in out]
    if missing:
        raise SystemExit(f"no --model for camera(s) {missing}")
    return out


def goal_offsets(rig, p2p) -> list[np.ndarray]:
    """Teaching by showing: the object-minus-target offsets in a render of the robot at the goal."""
    from services.controller.engineered import EngineeredTaskFunction

    w = rig.world
    q = w.q
    w.teleport(w.goal_q)
    imgs = [rig.renderers[c].render(w.snapshot(), camera=c) for c in rig.cameras]
    w.teleport(q)
    return EngineeredTaskFunction.offsets_from_goal_images(p2p, imgs)


def run_trials(controller: str, args: argparse.Namespace, cameras: tuple[str, ...], runners: dict | None) -> list[dict]:
    from services.controller.__main__ import uvs_settings_from_args
    from services.controller.config import task_colours
    from services.controller.engineered import EngineeredTaskFunction, point_to_point_for
    from services.controller.servo import LearnedTaskFunction, run_servo
    from tools.eval.simrig import SimRig

    args.task_function = controller
    settings = uvs_settings_from_args(args)
    rig = SimRig(robot=args.robot, task=args.task, seed=args.seed, cameras=cameras, runners=runners)
    out = []
    warm = None
    try:
        for i in range(args.trials):
            seed = args.seed + i
            rig.world.reset(seed)
            if controller == "engineered":
                p2p = point_to_point_for(*task_colours(args.task))
                tf = EngineeredTaskFunction(p2p, goal_offsets(rig, p2p) if args.goal == "render" else None)
            else:
                tf = LearnedTaskFunction()
            res = run_servo(rig, tf, settings, warm_start=warm if args.warm else None)
            warm = res.warm_start or warm
            s = res.summary().model_dump()
            s.update(controller=controller, seed=seed)
            out.append(s)
            print(_line(s), flush=True)
    finally:
        rig.close()
    return out


def _line(s: dict) -> str:
    m = s.get("move_kinds", {})
    tts = s.get("time_to_success_s")
    return (f"{s['controller']:10s} seed {s['seed']:4d}  {s['stop_reason']:18s} moves {s['moves']:4d} "
            f"(probe {m.get('probe', 0):3d} step {m.get('step', 0):3d} return {m.get('return', 0):3d})  "
            f"J0 {s['j0_time_s']:5.1f} s  px {s['start_pixel_error']:6.1f} -> {s['pixel_error']:6.1f}  "
            f"3D {100 * s['error_3d_m']:5.2f} cm  to success {'-' if tts is None else f'{tts:5.1f} s'}")


def _med_max(xs: list[float]) -> str:
    return f"{statistics.median(xs):.1f} / {max(xs):.1f}" if xs else "-"


def summarise(rows: list[dict]) -> list[str]:
    lines = ["controller  n  success(<20px)  converged  false converged(>20px)  moves med/max (success: med)  "
             "probes med/max  J0 s med/max  px end mean/max  3D cm mean/max"]
    for tf in dict.fromkeys(r["controller"] for r in rows):
        mine = [r for r in rows if r["controller"] == tf]
        ok = [r for r in mine if r["pixel_error"] < SUCCESS_PX]
        conv = [r for r in mine if r["stop_reason"] == "converged"]
        false = [r for r in conv if r["pixel_error"] >= SUCCESS_PX]
        px = [r["pixel_error"] for r in mine]
        cm = [100 * r["error_3d_m"] for r in mine]
        ok_moves = f"{statistics.median([r['moves'] for r in ok]):.0f}" if ok else "-"
        lines.append(
            f"{tf:10s} {len(mine):2d}  {len(ok):2d}/{len(mine):<2d}           {len(conv):2d}/{len(mine):<2d}      "
            f"{len(false):2d}                      {_med_max([r['moves'] for r in mine])} ({ok_moves})          "
            f"{_med_max([r['j0_moves'] for r in mine])}      {_med_max([r['j0_time_s'] for r in mine])}   "
            f"{statistics.mean(px):.1f} / {max(px):.1f}       {statistics.mean(cm):.2f} / {max(cm):.2f}")
    return lines


def run(args: argparse.Namespace) -> int:
    cameras = tuple(args.camera or ["main", "left"])
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    rows: list[dict] = []
    for c in controllers:
        if c == "learned" and not args.model:
            print("learned: skipped (no --model)", file=sys.stderr)
            continue
        rows += run_trials(c, args, cameras, _models(args.model, cameras) if c == "learned" else None)
    print()
    print("\n".join(summarise(rows)))
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0
