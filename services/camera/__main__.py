"""`eyehand run camera --source sim|video:PATH|device:N [--camera main] [--fps 30]`"""

from __future__ import annotations

import argparse

from services.bus import add_bus_arguments, bus_settings_from_args
from services.runtime import run_until_signal


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="eyehand run camera", description="Publish camera frames: a MuJoCo render of "
                                "the simulated world, a video file, or a webcam.")
    p.add_argument("--source", default="sim", help="sim | video:PATH | device:N (default: %(default)s)")
    p.add_argument("--camera", default="main", help="camera name in keys; for sim also the scene camera: main or side")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate cap; 0 = every world state (lockstep)")
    p.add_argument("--size", type=int, nargs=2, default=[580, 580], metavar=("W", "H"))
    p.add_argument("--noise", type=float, default=0.0, help="sim: Gaussian pixel noise std (0..50)")
    p.add_argument("--loop", action="store_true", help="video: loop the file")
    p.add_argument("--hide-carrier", action="store_true",
                   help="sim: paint the robot gray (from the renderer's segmentation), as the demos of a model "
                        "trained with `eyehand demos generate --hide-carrier` show their hand; such a model's "
                        "reward service refuses frames that do not hide it")
    p.add_argument("--hide-scene", action="store_true",
                   help="sim: paint everything but the task's object and target gray (the robot too), as the demos "
                        "of a model trained with `eyehand demos generate --hide-scene` show them")
    add_bus_arguments(p)
    args = p.parse_args(argv)
    if not 0 <= args.noise <= 50:
        p.error(f"--noise {args.noise} is out of range 0..50")
    if not 0 <= args.fps <= 1000:
        p.error(f"--fps {args.fps} is out of range 0..1000")
    for flag, on in (("--hide-carrier", args.hide_carrier), ("--hide-scene", args.hide_scene)):
        if on and args.source != "sim":
            p.error(f"{flag} needs --source sim: only the simulator's renderer knows which pixels are the robot")
    from services.camera.node import serve
    from services.camera.sources import SourceError

    def body(stop):
        try:
            serve(args.source, args.camera, args.fps, tuple(args.size), args.noise, args.loop, bus_settings_from_args(args),
                  stop, hide_carrier=args.hide_carrier, hide_scene=args.hide_scene)
        except SourceError as exc:
            raise ValueError(str(exc)) from None

    return run_until_signal(body)


if __name__ == "__main__":
    raise SystemExit(main())
