"""`eyehand eval`: the paper's Tables I-III (and an ablation) through the real services, measuring
today's recipe beside the paper's method as written."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from tools.eval.plan import ROBOT_NAMES

DESCRIPTION = """\
Plan the rows of the paper's tables and measure today's recipe beside the paper's method. Table I:
four tasks x {paper: the method as written (camera main, gray whole frames); hand: today's recipe
(bare-hand demos, cameras main and left, `eyehand train`'s and the controller's defaults, scene-hidden
demos and cameras where a task's colour is too pale for focus colours); tool: the same on gripper-tool demos;
engineered: the colour-blob baseline}, plus stack_blocks with more demos. Table II: seven variations
of stack_blocks. Table III: plug_in and stack_blocks with 1, 5, 11 demos, each on independent demo
draws. The ablation switches one change from the paper back per row; the camera rows compare one
camera with two. Renders demos and trains models where the cache lacks them (by `eyehand demos
generate` and `eyehand train`), then runs seeded trials through the real services in the lockstep
clock, two rigs at a time with --jobs 2. Writes OUT/report.md (with the issue's targets, met or
missed), OUT/report.html, OUT/results.json (every trial's raw result) and OUT/figures/.

  eyehand eval --quick                      # one task, small models, 2 trials a row
  eyehand eval                              # everything (hours on 2 cores: see --dry-run)
  eyehand eval --tables I --tasks stack_blocks,plug_in --trials 10
  eyehand eval --report-only                # rebuild the report from OUT/results.json
  eyehand eval --compare base=runs/a ens=runs/b   # two runs' results side by side
"""


def _csv(text: str) -> tuple[str, ...]:
    return tuple(p.strip() for p in text.split(",") if p.strip())


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(p) for p in _csv(text))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers") from e


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from tools.eval.plan import METHODS, TABLE_III_TASKS, TABLES, TASKS, VARIATIONS

    parser.description = DESCRIPTION
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--tables", type=_csv, default=None, help=f"comma-separated from {','.join(TABLES)} (default all)")
    parser.add_argument("--tasks", type=_csv, default=None,
                        help=f"Table I tasks, from {','.join(TASKS)} (default all); Table III runs those of "
                             f"{','.join(TABLE_III_TASKS)} among them")
    parser.add_argument("--variations", type=_csv, default=None,
                        help=f"Table II variations, from {','.join(VARIATIONS)} (default all)")
    parser.add_argument("--methods", type=_csv, default=None,
                        help=f"Table I methods, from {','.join(METHODS)} (default all); the other tables' learned "
                             "rows use hand when given, else tool, else paper")
    parser.add_argument("--trials", type=int, default=None, help="seeded trials per row (default 10; --quick 2)")
    parser.add_argument("--seed", type=int, default=0, help="first start seed; trial i uses seed+i in every row")
    parser.add_argument("--jobs", type=int, default=2, help="rows run at the same time, each its own services and bus")
    parser.add_argument("--out", type=Path, default=Path("reports"), help="report folder (default reports/)")
    parser.add_argument("--demos", type=int, default=None, help="demos per model (default 11, the paper's; --quick 3)")
    parser.add_argument("--extra-demos", type=int, default=None,
                        help="Table I extra stack_blocks row with this many demos, e.g. 60 (default: none)")
    parser.add_argument("--demo-counts", type=_ints, default=None, help="Table III demo counts (default 1,5,11)")
    parser.add_argument("--draws", type=int, default=None,
                        help="Table III: independent demo draws per count (default 3; --quick 1)")
    parser.add_argument("--epochs", type=int, default=None, help="training epochs per model (default: the trainer's; --quick 4); no time budget")
    parser.add_argument("--max-frames", type=int, default=None, help="frames per demo at most (default 150; --quick 60)")
    parser.add_argument("--codec", choices=["mp4", "lossless"], default=None,
                        help="demo videos: mp4 (default) or lossless, which removes the codec gap to raw live frames")
    parser.add_argument("--max-steps", type=int, default=None, help="servo steps per trial at most (default 60; --quick 30)")
    parser.add_argument("--quick", action="store_true",
                        help="few trials, stack_blocks only, hand and engineered methods, one demo draw, small demo "
                             "sets, short training (given options still win)")
    parser.add_argument("--train-args", type=shlex.split, default=None, metavar="ARGS",
                        help="more `eyehand train` options for the rows of today's recipe (hand, tool and the tables "
                             "built on them; not the paper's rows), e.g. --train-args=\"--ensemble 0.35,0.8\" (with '='): a recipe "
                             "change measured through the services (its own models and cache keys)")
    parser.add_argument("--robot", default=None, choices=ROBOT_NAMES,
                        help="the robot every row drives (default arm6); the models are the same, learned from "
                             "the demos, so gantry3 measures whether a task function carries over to another robot")
    parser.add_argument("--hide-scene", default=None, choices=["pale", "all", "none"],
                        help="which tasks' hand and tool demos, and their sim cameras, show only the object and the "
                             "target (`demos generate --hide-scene`): pale (default: tasks with a part of the object "
                             "or target too pale for focus colours: plug_in's white socket, screw_driver's gray "
                             "shaft), all, or none (pale tasks then hide only their carrier: whole frames)")
    parser.add_argument("--servo-args", type=shlex.split, default=None, metavar="ARGS",
                        help="more `eyehand run controller` options for the same rows, e.g. --servo-args=\"--reprobe-after 2\"")
    parser.add_argument("--cache-dir", type=Path, default=None,
                        help="demos, models and service logs (default $EYEHAND_CACHE/eval or ~/.cache/eyehand/eval)")
    parser.add_argument("--trial-timeout", type=float, default=600.0, help="seconds one trial may take (default 600)")
    parser.add_argument("--rerun", action="store_true",
                        help="run every row's trials again, also those an earlier run of the same code finished "
                             "(by default such rows, e.g. of an interrupted run, are taken from the cache)")
    parser.add_argument("--dry-run", action="store_true", help="print the plan and a time estimate; run nothing")
    parser.add_argument("--report-only", action="store_true", help="rebuild the report from OUT/results.json")
    parser.add_argument("--compare", nargs="+", default=None, metavar="[LABEL=]DIR",
                        help="print earlier runs' results side by side (markdown: every table entry's successes and "
                             "servo cost, then each run's mean and worst entry) and exit; runs nothing")
    parser.add_argument("--note", action="append", default=[], metavar="TEXT",
                        help="a line for the report's Notes (repeatable; with --report-only: added to results.json)")
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bars")
    parser.set_defaults(func=run)


def settings_from_args(args: argparse.Namespace):
    from tools.eval.plan import QUICK, PlanSettings

    fields = dict(QUICK) if args.quick else {}
    given = dict(tables=args.tables, tasks=args.tasks, variations=args.variations, methods=args.methods,
                 trials=args.trials, demos=args.demos, demo_counts=args.demo_counts, epochs=args.epochs,
                 max_frames=args.max_frames, max_steps=args.max_steps, codec=args.codec, draws=args.draws,
                 train_args=None if args.train_args is None else tuple(args.train_args),
                 servo_args=None if args.servo_args is None else tuple(args.servo_args), robot=args.robot,
                 hide_scene=args.hide_scene)
    fields.update({k: v for k, v in given.items() if v is not None})
    if args.extra_demos is not None:
        fields["extra_demos"] = args.extra_demos or None
    if args.demos is not None and args.demo_counts is None:
        fields["demo_counts"] = tuple(c for c in fields.get("demo_counts", (1, 5, 11)) if c <= args.demos)
    fields["seed"] = args.seed
    return PlanSettings(**fields)


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from tools.eval.artifacts import default_cache_dir, estimate_s
    from tools.eval.pipeline import PipelineError, code_version, command_line, execute
    from tools.eval.plan import PlanError, build_plan
    from tools.eval.report import dump_results, load_results, write_report

    out: Path = args.out
    if args.compare:
        from tools.eval.compare import CompareError, compare, load_run, parse_run

        try:
            runs = [(label, load_run(path)) for label, path in map(parse_run, args.compare)]
            print(compare(runs), end="")
        except CompareError as e:
            print(f"eyehand eval: {e}", file=sys.stderr)
            return 2
        return 0
    if args.report_only:
        path = out / "results.json"
        if not path.is_file():
            print(f"eyehand eval: {path} does not exist (run an evaluation first)", file=sys.stderr)
            return 2
        results = load_results(path)
        if args.note:
            results["notes"] = [*results.get("notes", []), *args.note]
            dump_results(results, path)
        files = write_report(results, out)
        print(f"report: {files['md']}\nhtml: {files['html']}", file=sys.stderr)
        return 0
    if not 1 <= args.jobs <= 8:
        print(f"eyehand eval: --jobs {args.jobs} is out of range 1..8", file=sys.stderr)
        return 2
    try:
        settings = settings_from_args(args)
        plan = build_plan(settings)
    except (ValidationError, PlanError) as e:
        print(f"eyehand eval: invalid settings: {e}", file=sys.stderr)
        return 2
    from tools.lab import check_options

    bad = check_options(list(settings.train_args), list(settings.servo_args), settings.max_steps)
    if bad:  # before hours of demos and training, not when the first model or row fails
        print(f"eyehand eval: {bad}", file=sys.stderr)
        return 2
    cache = args.cache_dir or default_cache_dir()
    est = estimate_s(plan, cache, args.jobs, args.trial_timeout)
    n_trials = len(plan.rows) * len(plan.seeds)
    print(f"plan: {len(plan.rows)} rows x {len(plan.seeds)} trials = {n_trials} trials, {len(plan.models())} models, "
          f"{len(plan.demo_needs())} demo sets; estimate {sum(est.values()) / 60:.0f} min "
          f"(demos {est['demos_s'] / 60:.0f}, training {est['train_s'] / 60:.0f}, field checks {est['fields_s'] / 60:.0f}, "
          f"trials {est['trials_s'] / 60:.0f}) "
          f"with --jobs {args.jobs}", file=sys.stderr)
    if args.dry_run:
        for t, entries in plan.tables.items():
            for e in entries:
                print(f"  {t:9s} {e.label:55s} row {e.row}")
        return 0
    if code_version()["local_changes"]:
        print("eyehand eval: WARNING: the tree has local changes; the report will say so at its top, and no commit "
              "holds the code behind its figures (commit or stash them first for a report you can cite)", file=sys.stderr)
    try:
        results = execute(plan, cache, out, jobs=args.jobs, progress=args.progress, trial_timeout_s=args.trial_timeout,
                          rerun=args.rerun, command=command_line("eval"), quick=args.quick, estimate_s=est,
                          settings=settings.model_dump(mode="json"), notes=list(args.note))
    except PipelineError as e:
        print(f"eyehand eval: {e}", file=sys.stderr)
        return 1
    files = write_report(results, out)
    trials = results["trials"]
    ok = sum(t["success_px"] for t in trials)
    print(f"{len(trials)} trials in {results['wall_s'] / 60:.1f} min: {ok} pixel successes; report {files['md']}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="python -m tools.eval.cli")
    add_arguments(p)
    sys.exit(run(p.parse_args()))
