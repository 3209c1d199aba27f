"""`eyehand demo` (= `make demo`): the whole pipeline on this machine, no GPU, no server.

A two-row evaluation plan (the learned task function and the engineered baseline on the same
seeded starts) run through the same path as `eyehand eval` (tools/eval/pipeline.py): render the
demonstration videos and train one task function per camera (both cached by eval's keys, which
include the scene and training code), start robot-sim, cameras, reward and controller as separate
processes on a private loopback bus, run the trials, and write OUT/<stamp>/ with report.md,
report.html, results.json and figures/ (execution curves, start and end frames, learning curves).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from tools.processes import ROOT

CACHE = ROOT / "cache" / "demo"
FIRST_SEED = 100


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default="stack_blocks", help="task (default: %(default)s)")
    parser.add_argument("--demos", type=int, default=11, help="number of demonstrations (default %(default)s, as the paper)")
    parser.add_argument("--carrier", choices=["gripper-tool", "hand"], default="hand",
                        help="what the demonstrator carries the object with (default: %(default)s)")
    parser.add_argument("--codec", choices=["mp4", "lossless"], default="lossless",
                        help="demo videos: lossless (default: no codec noise, like live frames) or mp4")
    parser.add_argument("--cameras", default="main,left", type=lambda v: tuple(c for c in v.split(",") if c),
                        help="comma-separated cameras, one task function per camera (default: %(default)s; one camera "
                             "cannot see depth)")
    parser.add_argument("--focus", default="auto", metavar="off|auto|#RRGGBB,...",
                        help="object-centred input of the task functions (`eyehand train --focus`; use with "
                             "--cameras main,left; default: %(default)s)")
    parser.add_argument("--erase", type=int, default=2, metavar="N",
                        help="`eyehand train --erase N` (under focus: gray occluders on the object; default: %(default)s)")
    parser.add_argument("--trials", type=int, default=3, help="trials per controller (default: %(default)s)")
    parser.add_argument("--train-budget", type=float, default=0.0,
                        help="training time budget in seconds per model (default 0: none, all epochs)")
    parser.add_argument("--step", choices=["transpose", "pinv"], default="transpose", help="UVS step rule")
    parser.add_argument("--max-steps", type=int, default=60,
                        help="servo steps per learned trial at most (default %(default)s, as eyehand eval)")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "demo", help="report folder root")
    parser.add_argument("--fresh", action="store_true", help="ignore cached demos and models")
    parser.add_argument("--cache-dir", type=Path, default=CACHE, help="where demos and models are kept (default: %(default)s)")
    parser.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), metavar="N",
                        help="models trained and rows run N at a time (default %(default)s: this machine's cores, at "
                             "most 2 for the two cameras' models and the two rows); demos render on every core")
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bars")


def demo_plan(args: argparse.Namespace):
    """The demo as an evaluation plan: a learned row and an engineered row, table `demo`.

    The engineered baseline's desired views are the last frames of the same demos' first video."""
    from schemas.tasks import TASKS
    from tools.eval.plan import DemoSet, ModelSpec, Plan, RowSpec, TableEntry, TrainOptions

    demos = DemoSet(task=args.task, carrier=args.carrier, seed=1, codec=args.codec)
    train = TrainOptions(focus=args.focus, erase=args.erase, time_budget_s=args.train_budget)
    models = tuple(ModelSpec(demos=demos, count=args.demos, camera=c, d=TASKS[args.task].dof, train=train)
                   for c in args.cameras)
    learned = RowSpec(task=args.task, method="hand" if args.carrier == "hand" else "tool", controller="learned",
                      cameras=args.cameras, step=args.step, models=models, max_steps=args.max_steps)
    engineered = RowSpec(task=args.task, method="engineered", controller="engineered", cameras=args.cameras,
                         goal_demos=demos)
    rows = {r.key(): r for r in (learned, engineered)}
    table = [TableEntry(table="demo", label=r.controller, row=r.key()) for r in (learned, engineered)]
    return Plan(rows=rows, tables={"demo": table}, seeds=[FIRST_SEED + i for i in range(args.trials)])


def _forget(plan, cache: Path) -> None:
    """--fresh: the cache's demo sets and models of this plan count as not made."""
    from tools.eval.artifacts import demos_dir, model_path

    for ds, _n, _cams in plan.demo_needs().values():
        (demos_dir(cache, ds) / "done.json").unlink(missing_ok=True)
    for m in plan.models().values():
        (model_path(cache, m).parent / "done.json").unlink(missing_ok=True)


def run(args: argparse.Namespace) -> int:
    from tools.eval.document import markdown_table
    from tools.eval.pipeline import PipelineError, command_line, execute
    from tools.eval.report import SUCCESS_TEXT, build_tables, code_line, write_report

    if args.jobs < 1:
        print(f"eyehand demo: --jobs {args.jobs} must be at least 1", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    plan = demo_plan(args)
    if args.fresh:
        _forget(plan, args.cache_dir)
    out = args.out / time.strftime("%Y%m%d-%H%M%S")
    print(f"demo: {args.demos} {args.carrier} demos of {args.task} ({', '.join(args.cameras)}), one task function per "
          f"camera (train's defaults), then {args.trials} trials each with the learned and the engineered controller through the services "
          f"(cache {args.cache_dir})", flush=True)
    meta = {"task": args.task, "demos": args.demos, "carrier": args.carrier, "codec": args.codec,
            "cameras": list(args.cameras), "focus": args.focus, "erase": args.erase, "step": args.step,
            "max_steps": args.max_steps}
    try:
        # rerun: the demo shows the loop running each time; only demos and models come from the cache
        results = execute(plan, args.cache_dir, out, jobs=args.jobs, progress=args.progress, command=command_line("demo"),
                          settings=meta, rerun=True)
    except PipelineError as e:
        print(f"eyehand demo: {e}", file=sys.stderr)
        return 1
    intro = [f"Generated by `{results['command']}` on {results['started']}; took {results['wall_s'] / 60:.1f} min "
             f"(demos and training {results['prepare_s'] / 60:.1f} min, trials {results['trials_s'] / 60:.1f} min).",
             f"Task {args.task}: {args.demos} {args.carrier} demos, cameras {', '.join(args.cameras)}, focus {args.focus}, "
             f"erase {args.erase}; {args.trials} seeded start{'s' if args.trials > 1 else ''} (seeds {plan.seeds[0]}..{plan.seeds[-1]}), the same for "
             f"both controllers; learned: step {args.step}, at most {args.max_steps} servo steps.",
             SUCCESS_TEXT, code_line(results["code"])]
    files = write_report(results, out, title="eyehand demo", intro=intro)
    print()
    print(next(markdown_table(t) for t in build_tables(results) if t.key == "demo"))
    print(f"report: {files['md']}  (total {time.monotonic() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    add_arguments(p)
    sys.exit(run(p.parse_args()))
