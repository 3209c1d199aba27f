"""`eyehand run robot-sim --robot arm6 --task stack_blocks [--variation V] [--seed S] [--clock realtime|lockstep]`"""

from __future__ import annotations

import argparse

from services.bus import add_bus_arguments, bus_settings_from_args
from services.robot_sim.config import RobotSimSettings
from services.runtime import run_until_signal


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="eyehand run robot-sim", description="A simulated robot (MuJoCo) in a task scene, "
                                "driven by joint position commands on the bus.")
    p.add_argument("--robot", default="arm6", help="arm6, gantry3, or a path to an MJCF file (services/robot_sim/robots/README.md)")
    p.add_argument("--task", default="stack_blocks", help="stack_blocks, plug_in, plug_in_6dof, screw_driver")
    p.add_argument("--variation", default=None, help="change_target1/2, background1/2, object_occlusion, target_occlusion, change_illumination")
    p.add_argument("--seed", type=int, default=0, help="start pose seed")
    p.add_argument("--clock", choices=["realtime", "lockstep"], default="realtime",
                   help="realtime: physics at wall speed; lockstep: each command settles at once (evaluation)")
    p.add_argument("--id", default=None, help="robot id in keys (default: model name)")
    p.add_argument("--max-step", type=float, default=0.1, help="max joint target change per command (default: %(default)s)")
    p.add_argument("--watchdog", type=float, default=0.5,
                   help="realtime: hold position after this many seconds without a command or a repeat while moving")
    p.add_argument("--handover", type=float, default=1.0,
                   help="another controller session may take over after the current one is silent this long (s)")
    p.add_argument("--clock-skew", type=float, default=0.5, help="refuse commands stamped further in the future (s)")
    p.add_argument("--allow-reset", action="store_true",
                   help="answer reset queries (evaluation, trials); off by default: any peer could reset the robot")
    add_bus_arguments(p)
    args = p.parse_args(argv)
    settings = RobotSimSettings(robot=args.robot, task=args.task, variation=args.variation, seed=args.seed, clock=args.clock,
                                id=args.id, max_step=args.max_step, watchdog_s=args.watchdog, handover_s=args.handover,
                                max_clock_skew_s=args.clock_skew, allow_reset=args.allow_reset)
    from services.robot_sim.node import serve

    return run_until_signal(lambda stop: serve(settings, bus_settings_from_args(args), stop))


if __name__ == "__main__":
    raise SystemExit(main())
