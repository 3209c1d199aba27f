"""`eyehand run controller [--robot ID] [--task-function learned|engineered] [--step transpose|pinv]`

Engineered: the colours to track come from `--object-rgb`/`--target-rgb`, or else from `--task`
(a catalogue task's colours; a real rig names its own).
"""

from __future__ import annotations

import argparse

from schemas.tasks import TASKS
from services.bus import add_bus_arguments, bus_settings_from_args
from services.controller.config import ControllerSettings, task_colours
from services.controller.uvs import UVSSettings
from services.runtime import run_until_signal


def add_uvs_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("servo (UVS)")
    g.add_argument("--step", choices=["transpose", "pinv"], default="transpose",
                   help="transpose: gradient step J^T R_max (default); pinv: the paper's J^+ R_max")
    g.add_argument("--max-step", type=float, default=0.05, help="trust region on ||dq|| per step (rad or m)")
    g.add_argument("--probe", type=float, default=0.02, help="J0 exploration amplitude (rad or m)")
    g.add_argument("--j0", choices=["one_sided", "central", "random"], default="one_sided",
                   help="J0 probes: one_sided staircase, n + 1 moves (default); central -p/+2p/-p per joint, 3n moves")
    g.add_argument("--j0-return", choices=["on", "off"], default="on",
                   help="one_sided: end the staircase with a move back to its start (on, n + 1 moves) or servo on "
                        "from its end (off, n moves: one probe move less per J0 and re-probe)")
    g.add_argument("--max-steps", type=int, default=60, help="servo steps before stopping")
    g.add_argument("--patience", type=int, default=15, help="steps without improvement before stopping")
    g.add_argument("--max-reestimates", type=int, default=3, help="cap on convergence checks and J0 re-probes")
    g.add_argument("--tolerance", type=float, default=UVSSettings.model_fields["tolerance"].default,
                   help="engineered: converged when every camera's point error is at most this (px)")
    g.add_argument("--refine", choices=["auto", "on", "off"], default="auto",
                   help="learned: after a bad step re-probe J (one-sided) at the halved trust-region scale "
                        "(auto: on for the learned task function, whose rewards saturate; see reports/)")
    g.add_argument("--reprobe-after", type=int, default=UVSSettings.model_fields["reprobe_after"].default,
                   help="refine: bad steps in a row (Broyden in between) before J is re-probed at the halved scale")
    g.add_argument("--converge-progress", type=float, default=0.05,
                   help="learned, models without a goal level: converged when no check probe away from the best pose "
                        "scores a mean reward above this in any camera (set it above the task function's noise)")
    g.add_argument("--goal-gap", choices=["auto", "off"], default="auto",
                   help="learned: auto uses the goal gap where the models know their goal level; off servos on "
                        "the probes alone (converged when no check probe improves)")
    g.add_argument("--goal-tolerance", type=float, default=0.2,
                   help="learned, models with a goal level: converged when every camera's goal gap "
                        "tanh(goal level - potential here) is at most this; a check that finds no better "
                        "probe while the gap is larger stops local_optimum")
    g.add_argument("--optimum-tolerance", type=float, default=UVSSettings.model_fields["optimum_tolerance"].default,
                   help="learned, models with a goal level: where a check finds no better probe, converged when every "
                        "camera's goal gap is at most this (at least --goal-tolerance; default %(default)s), else an "
                        "escape, then local_optimum")
    g.add_argument("--step-to-gap", choices=["on", "off"], default="on" if UVSSettings.model_fields["step_to_gap"].default
                   else "off", help="learned, models with a goal level: size each step so its predicted reward matches "
                   "the goal gap (shorter near the goal) instead of always the trust region's length")
    g.add_argument("--backtrack", choices=["on", "off"], default="on" if UVSSettings.model_fields["backtrack"].default
                   else "off", help="learned (refine): after a bad step try half the step along the same direction "
                   "before re-probing J; a second bad step in a row re-probes")
    g.add_argument("--gap-check", choices=["on", "off"], default="on" if UVSSettings.model_fields["gap_check"].default
                   else "off", help="learned, models with a goal level: when every goal gap is within tolerance, probe "
                   "around the pose (a convergence check) and claim converged only if no probe improves; off: the gap "
                   "alone decides")
    g.add_argument("--escapes", type=int, default=UVSSettings.model_fields["escapes"].default,
                   help="learned, models with a goal level: at a local optimum look --escape-reach out along each "
                        "joint and back this many times, and go on from the end of smallest goal gap if it beats "
                        "the optimum's (0: stop local_optimum at once)")
    g.add_argument("--min-object-share", type=float, default=UVSSettings.model_fields["min_object_share"].default,
                   metavar="SHARE", help="learned: a move that leaves a view showing under this share of the object's "
                   "pixels at the goal (where the models know them) is undone, and --unseen-steps of those stop "
                   "lost_view at the best pose (e.g. 0.25; default %(default)s: off)")
    g.add_argument("--unseen-steps", type=int, default=UVSSettings.model_fields["unseen_steps"].default, metavar="N",
                   help="learned: servo steps that leave a view (under --min-object-share), each undone like a bad "
                   "step, before the servo stops lost_view (default %(default)s; 0: stop at the first)")
    g.add_argument("--escape-reach", type=float, default=UVSSettings.model_fields["escape_reach"].default,
                   help="how far an escape looks from the local optimum (rad or m, in moves of at most --max-step)")
    g.add_argument("--learned-signal", choices=["reward", "potential", "auto"],
                   default=ControllerSettings.model_fields["learned_signal"].default,
                   help="learned: servo on the reward R(a -> b), probing J and re-probing it after bad steps (reward, "
                        "the paper's), or drive each view's goal level - potential to zero as an error with the step "
                        "J^+ e, which does not saturate far out (potential: one J0 and Broyden updates; needs models "
                        "with a goal level), or auto: the potential where the models tell their goal level (and, where it "
                        "stalls with under half its error gone, the reward from there on), else the reward "
                        "(default %(default)s)")
    g.add_argument("--level-tolerance", type=float, default=ControllerSettings.model_fields["level_tolerance"].default,
                   help="learned potential: converged when every view's error norm is within this (default %(default)s)")
    g.add_argument("--level-optimum", type=float, default=ControllerSettings.model_fields["level_optimum"].default,
                   help="learned potential: where no step gains any more, converged when the best pose's error "
                        "norm is within this in every view, else no_progress (default %(default)s; 0: never)")
    g.add_argument("--fold-undo", choices=["on", "off"], default="on" if UVSSettings.model_fields["fold_undo"].default
                   else "off", help="error target (engineered, learned potential): a bad step's way back and the next "
                   "step from the pose before it in one move (default %(default)s); off: undo, then step")
    g.add_argument("--fold-j0", choices=["on", "off"], default="on" if UVSSettings.model_fields["fold_j0"].default
                   else "off", help="error target: a one-sided J0's way back folded into the first step the same way "
                   "(n probes instead of n + 1; default %(default)s)")
    g.add_argument("--min-scale", type=float, default=0.125,
                   help="smallest trust-region scale: a bad step there checks for convergence (learned) or re-probes J0")


def uvs_settings_from_args(args: argparse.Namespace) -> UVSSettings:
    refine = args.refine == "on" or (args.refine == "auto" and getattr(args, "task_function", "learned") == "learned")
    return UVSSettings(step_rule=args.step, max_step=args.max_step, probe=args.probe, j0_scheme=args.j0, j0_return=args.j0_return == "on",
                       max_steps=args.max_steps,
                       patience=args.patience, max_reestimates=args.max_reestimates, tolerance=args.tolerance,
                       refine=refine, min_scale=args.min_scale, converge_progress=args.converge_progress,
                       reprobe_after=args.reprobe_after, goal_tolerance=args.goal_tolerance,
                       optimum_tolerance=args.optimum_tolerance,
                       use_goal_gap=args.goal_gap == "auto", step_to_gap=args.step_to_gap == "on",
                       gap_check=args.gap_check == "on", backtrack=args.backtrack == "on", escapes=args.escapes, escape_reach=args.escape_reach,
                       min_object_share=args.min_object_share, unseen_steps=args.unseen_steps,
                       fold_undo=args.fold_undo == "on", fold_j0=args.fold_j0 == "on")


def rgb_arg(text: str) -> tuple[int, int, int]:
    """`R,G,B`, each 0..255."""
    try:
        rgb = tuple(int(x) for x in text.split(","))
    except ValueError:
        rgb = ()
    if len(rgb) != 3 or not all(0 <= x <= 255 for x in rgb):
        raise argparse.ArgumentTypeError(f"{text!r} is not R,G,B with each 0..255")
    return rgb


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="eyehand run controller", description="Uncalibrated visual servoing driven by "
                                "a learned task function (reward service) or the engineered colour-blob baseline.")
    p.add_argument("--robot", default=None, help="robot id to drive (default: the first robot that appears)")
    p.add_argument("--camera", action="append", default=None, help="camera(s) to use; give twice for two views")
    p.add_argument("--task-function", choices=["learned", "engineered"], default="learned")
    p.add_argument("--task", default="stack_blocks", choices=sorted(TASKS),
                   help="engineered: track this catalogue task's object and target colours (default: %(default)s)")
    p.add_argument("--object-rgb", type=rgb_arg, default=None, metavar="R,G,B",
                   help="engineered: the object's colour, 0..255 each (instead of the task's)")
    p.add_argument("--target-rgb", type=rgb_arg, default=None, metavar="R,G,B",
                   help="engineered: the target's colour, 0..255 each (instead of the task's)")
    p.add_argument("--goal-image", action="append", default=[], metavar="FILE",
                   help="engineered: image of the goal state per camera (PNG/JPG or a demo video: its last frame)")
    p.add_argument("--no-autostart", action="store_true", help="wait for a start goal on controller/goal")
    p.add_argument("--once", action="store_true", help="exit after one finished servo run")
    add_uvs_arguments(p)
    add_bus_arguments(p)
    return p


def settings_from_args(args: argparse.Namespace) -> ControllerSettings:
    object_rgb, target_rgb = task_colours(args.task)
    return ControllerSettings(robot=args.robot, cameras=args.camera or ["main"], task_function=args.task_function,
                              object_rgb=args.object_rgb or object_rgb, target_rgb=args.target_rgb or target_rgb,
                              goal_images=args.goal_image, uvs=uvs_settings_from_args(args),
                              learned_signal=args.learned_signal, level_tolerance=args.level_tolerance,
                              level_optimum=args.level_optimum,
                              autostart=not args.no_autostart, once=args.once)


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    settings = settings_from_args(args)
    from services.controller.node import serve

    return run_until_signal(lambda stop: serve(settings, bus_settings_from_args(args), stop))


if __name__ == "__main__":
    raise SystemExit(main())
