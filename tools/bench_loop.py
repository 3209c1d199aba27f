"""`eyehand bench loop`: where the time of a servo step goes, what each trial cost, and steps per second.

Runs the engineered controller (no model needed) and, with --model, the learned one through
the real services in the same run, in the trial harness of `eyehand eval` (tools/eval/runner.py):
realtime clock for the per-section latency (command includes the robot's motion) and, per trial,
the robot moves (probes, steps, returns), the J0 robot time and the time to success (ground
truth, 20 px); lockstep for throughput.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from schemas import ServoSummary
from services.controller.servo import CycleTimer
from tools.eval.plan import RowSpec
from tools.eval.runner import RowRig

SECTIONS = CycleTimer.SECTIONS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", action="append", default=[], metavar="[CAM=]PATH",
                        help="task-function model (learned controller rows): one for every camera, or CAM=PATH each")
    parser.add_argument("--camera", action="append", default=None, help="camera(s) (default main); twice for two views")
    parser.add_argument("--trials", type=int, default=2)
    parser.add_argument("--seed", type=int, default=300)


def _row(name: str, summary: ServoSummary | None) -> list[str]:
    t = summary.timings if summary is not None else {}
    cells = [f"{t[s].median_ms:.1f} / {t[s].p99_ms:.1f}" if s in t else "-" for s in SECTIONS]
    return [name, *cells]


def _cost(name: str, res) -> str:
    k = res.summary.move_kinds if res.summary is not None else {}
    tts = res.summary.time_to_success_s if res.summary is not None else None
    px = "-" if res.pixel_error is None else f"{res.pixel_error:.1f}"
    return (f"{name:22s} {res.stop_reason:18s} {res.moves:5d} {k.get('probe', 0):6d} {k.get('step', 0):5d} "
            f"{k.get('return', 0):7d} {res.j0_time_s:6.1f} {'-' if tts is None else f'{tts:.1f}':>12s} {px:>7s}")


def run(args: argparse.Namespace) -> int:
    rows, rates, costs = [], [], []
    cameras = tuple(args.camera or ["main"])
    controllers = ["engineered"] + (["learned"] if args.model else [])
    if len(args.model) == 1 and "=" not in args.model[0]:
        models = {c: Path(args.model[0]) for c in cameras}
    else:
        models = {c: Path(p) for c, _, p in (m.partition("=") for m in args.model)}
    with tempfile.TemporaryDirectory() as tmp:
        for clock in ("realtime", "lockstep"):
            for tf in controllers:
                row = RowSpec(task="stack_blocks", method="engineered" if tf == "engineered" else "hand", controller=tf,
                              cameras=cameras)
                with RowRig(row, models, Path(tmp) / clock / tf, seed=args.seed, clock=clock) as rig:
                    for i in range(args.trials):
                        res, _start, _end = rig.trial(i, args.seed + i)
                        s = res.summary
                        if clock == "realtime":
                            rows.append(_row(f"{tf} seed {args.seed + i}", s))
                            costs.append(_cost(f"{tf} seed {args.seed + i}", res))
                        else:
                            rates.append((tf, 0.0 if s is None else s.moves / max(s.wall_s, 1e-9)))
    print("per-move latency, realtime clock, median / p99 ms (command includes the robot's motion;")
    print("reward = query round trip = transport + inference)")
    widths = [22] + [17] * len(SECTIONS)
    print("".join(h.ljust(w) for h, w in zip(["run", *SECTIONS], widths, strict=True)))
    for r in rows:
        print("".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))
    print("\nper trial, realtime clock (robot moves by kind; J0 and time to success in robot seconds):")
    print(f"{'run':22s} {'stop':18s} {'moves':>5s} {'probes':>6s} {'steps':>5s} {'returns':>7s} {'J0 s':>6s} "
          f"{'to success s':>12s} {'end px':>7s}")
    print("\n".join(costs))
    print("\nlockstep throughput (moves per second, wall clock):")
    for tf, rate in rates:
        print(f"  {tf:12s} {rate:6.1f} moves/s")
    return 0
