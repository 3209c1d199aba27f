"""`eyehand bench loop`: where the time of a servo step goes, and steps per second in lockstep.

Runs the engineered controller (no model needed) and, with --model, the learned one through
the real services, in the trial harness of `eyehand eval` (tools/eval/runner.py): realtime clock
for the per-section latency (command includes the robot's motion), lockstep for throughput.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from tools.eval.plan import RowSpec
from tools.eval.runner import RowRig

SECTIONS = ("command", "capture", "reward", "inference", "transport", "control")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", type=Path, default=None, help="task-function model (learned controller rows)")
    parser.add_argument("--trials", type=int, default=2)
    parser.add_argument("--seed", type=int, default=300)


def _row(name: str, summary: dict) -> list[str]:
    t = summary.get("timings", {})
    cells = [f"{t[s]['median_ms']:.1f} / {t[s]['p99_ms']:.1f}" if s in t else "-" for s in SECTIONS]
    return [name, *cells]


def run(args: argparse.Namespace) -> int:
    rows, rates = [], []
    controllers = ["engineered"] + (["learned"] if args.model else [])
    models = {"main": args.model} if args.model else {}
    with tempfile.TemporaryDirectory() as tmp:
        for clock in ("realtime", "lockstep"):
            for tf in controllers:
                row = RowSpec(task="stack_blocks", method="engineered" if tf == "engineered" else "hand", controller=tf)
                with RowRig(row, models, Path(tmp) / clock / tf, seed=args.seed, clock=clock) as rig:
                    for i in range(args.trials):
                        res, _start, _end = rig.trial(i, args.seed + i)
                        s = res.summary
                        if clock == "realtime":
                            rows.append(_row(f"{tf} seed {args.seed + i}", s))
                        else:
                            rates.append((tf, s.get("moves", 0) / max(s.get("wall_s", 1e-9), 1e-9)))
    print("per-move latency, realtime clock, median / p99 ms (command includes the robot's motion;")
    print("reward = query round trip = transport + inference)")
    widths = [22] + [17] * len(SECTIONS)
    print("".join(h.ljust(w) for h, w in zip(["run", *SECTIONS], widths, strict=True)))
    for r in rows:
        print("".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))
    print("\nlockstep throughput (moves per second, wall clock):")
    for tf, rate in rates:
        print(f"  {tf:12s} {rate:6.1f} moves/s")
    return 0
