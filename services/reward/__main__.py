"""`eyehand run reward --model M [--camera main] [--device auto] [--rigs R1,R2,...] [--batch-window MS]`: the task function as a service."""

from __future__ import annotations

import argparse
import logging

from services.bus import add_bus_arguments, bus_settings_from_args
from services.reward.config import RewardSettings, parse_model_args, parse_rigs
from services.runtime import run_until_signal

log = logging.getLogger("eyehand.reward")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="eyehand run reward", description=__doc__)
    p.add_argument("--model", action="append", required=True, metavar="[CAMERA=]PATH",
                   help="task-function model (safetensors); CAMERA=PATH for one camera (repeatable)")
    p.add_argument("--camera", action="append", default=None, help="camera to serve (repeatable; default: main)")
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu, cuda, cuda:N")
    p.add_argument("--buffer", type=int, default=64, help="frames kept per camera (default: %(default)s)")
    p.add_argument("--id", default="reward", help="liveliness id")
    p.add_argument("--rigs", default=None, metavar="R1,R2,...",
                   help="serve a fleet: these rigs' namespaces at once, each with its own frame rings, models shared "
                        "(replaces --rig for the service's keys)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default: %(default)s; 0: one per core)")
    p.add_argument("--batch-window", type=float, default=RewardSettings.model_fields["batch_window_ms"].default, metavar="MS",
                   help="frames of all cameras and rigs arriving within this window go through the network as one "
                        "batch (default: %(default)s ms; 0: one frame at a time)")
    p.add_argument("--batch-max", type=int, default=RewardSettings.model_fields["batch_max"].default,
                   help="most frames or pairs in one batch (default: %(default)s)")
    add_bus_arguments(p)
    args = p.parse_args(argv)
    try:
        settings = RewardSettings(cameras=args.camera or ["main"], models=parse_model_args(args.model),
                                  device=args.device, buffer=args.buffer, rigs=parse_rigs(args.rigs), threads=args.threads,
                                  batch_window_ms=args.batch_window, batch_max=args.batch_max)
    except ValueError as exc:
        p.error(str(exc))
    from services.reward.node import serve

    return run_until_signal(lambda stop: serve(settings, bus_settings_from_args(args), stop, ident=args.id))


if __name__ == "__main__":
    raise SystemExit(main())
