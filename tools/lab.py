"""`eyehand lab`: one recipe on demo draws, in-process: train per camera, field check, seeded trials.

For research on the task function: it trains one model per camera on each demo draw with the
given train options, runs the field check of each pair (tools.train.field) and seeded servo trials
on the in-process rig (tools.eval.simrig: the same World, renderer, task function, command gate and
servo loop as the services, without the bus). `eyehand eval` is the through-the-services
measurement; this is the fast loop that chooses what eval should measure. Writes one JSON per
run and prints a row per draw plus the mean and the worst draw.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from schemas.tasks import judge

os.environ.setdefault("MUJOCO_GL", "egl")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("draws", nargs="+", type=Path,
                   help="demo folders, one per draw, each with main and left videos (eyehand demos generate "
                        "--cameras main,left)")
    p.add_argument("--train-args", default="", help="extra `eyehand train` options, quoted, e.g. '--goal-peak 0'")
    p.add_argument("--servo-args", default="",
                   help="extra `eyehand run controller` servo options, quoted, e.g. '--goal-tolerance 0.3'")
    p.add_argument("--tag", default="default", help="name of this recipe in the output")
    p.add_argument("--name", default=None,
                   help="the result file's name: OUT/TAG/result-NAME.json (default result.json, or result-ROBOT.json "
                        "for another robot); give one per --servo-args with --reuse, so runs do not overwrite each other")
    p.add_argument("--cameras", default="main,left", help="comma-separated cameras, one model each (default main,left)")
    p.add_argument("--robot", default="arm6", help="robot of the trials and the field check (default arm6)")
    p.add_argument("--starts", type=int, default=10, help="seeded starts per draw (default 10: seeds 0-9)")
    p.add_argument("--max-steps", type=int, default=60, help="servo steps per trial (default 60, as eval)")
    p.add_argument("--out", type=Path, default=Path("runs/lab"), help="models and results go here")
    p.add_argument("--no-trials", dest="trials", action="store_false", help="train and field check only")
    p.add_argument("--reuse", action="store_true",
                   help="use the models an earlier run of this tag left in OUT/TAG instead of training (e.g. to servo "
                        "another --robot with the same task functions)")
    p.add_argument("--ensemble", default="", metavar="TAG,TAG",
                   help="servo with the mean of the models these earlier tags left in OUT (same draws, cameras and "
                        "input settings) instead of training this tag's: R and the goal gap averaged over the members")
    p.add_argument("--frames", type=Path, default=None, metavar="DIR",
                   help="save each trial's start and end frames of every camera, and the end as its model saw it, "
                        "as DIR/TAG/DRAW/seedS.png (the result rows get each camera's goal gap at the end too)")
    p.add_argument("--table", action="store_true",
                   help="print the Markdown table of earlier runs instead: the positionals are their result.json files")
    p.add_argument("--task", default="stack_blocks",
                   help="--by-start: the task of the runs, for starts their trials did not record (default stack_blocks)")
    p.add_argument("--by-start", action="store_true",
                   help="like --table, but per draw and seeded start over all the runs given: how far out the start "
                        "is, how many runs succeeded from it, and where and why the others stopped")


def _model_path(out: Path, draw: Path, cam: str) -> Path:
    """Where a tag's folder keeps the model of one draw and camera."""
    return out / f"{draw.name}_{cam}.safetensors"


def train_argv(videos: list[Path], path: Path, extra: list[str]) -> list[str]:
    """`eyehand train` options of one camera's model: as `eyehand eval` trains (every demo of the
    draw, none held out; the lab runs its own field check over the cameras), then `extra`."""
    return [*map(str, videos), "--out", str(path), "--holdout", "0", "--no-probe", "--no-field",
            "--no-progress-bar", *extra]


def _train_pair(draw: Path, cams: list[str], out: Path, extra: list[str], reuse: bool = False) -> dict[str, Path]:
    from tools.train.cli import add_arguments as train_arguments
    from tools.train.cli import settings_from_args
    from tools.train.trainer import train

    models = {}
    for i, cam in enumerate(cams):
        # the generator writes the first camera as demo_XXX.<ext>, the others as demo_XXX_<cam>.<ext>
        videos = sorted(v for v in draw.iterdir() if v.suffix in (".avi", ".mp4") and v.stem.startswith("demo_"))
        pick = [v for v in videos if (v.stem.count("_") == 1 if i == 0 else v.stem.endswith("_" + cam))]
        if not pick:
            raise SystemExit(f"eyehand lab: {draw} has no {cam} videos")
        path = _model_path(out, draw, cam)
        if reuse and path.exists():
            models[cam] = path
            continue
        parser = argparse.ArgumentParser()
        train_arguments(parser)
        args = parser.parse_args(train_argv(pick, path, extra))
        train(args.demos, path, settings_from_args(args))
        models[cam] = path
    return models


def check_options(train_args: list[str], servo_args: list[str], max_steps: int) -> str | None:
    """What is wrong with the train and servo options, in words, or None."""
    from tools.train.cli import add_arguments as train_arguments
    from tools.train.cli import settings_from_args

    parser = argparse.ArgumentParser(prog="eyehand lab --train-args", exit_on_error=False)
    train_arguments(parser)
    try:
        ns, unknown = parser.parse_known_args(["--out", "x", *train_args])
        if unknown:
            return f"--train-args: unrecognized {' '.join(unknown)}"
        settings_from_args(ns)
    except (argparse.ArgumentError, ValueError) as e:
        return f"--train-args: {e}"
    try:
        servo_settings(max_steps, servo_args)
    except (argparse.ArgumentError, ValueError) as e:
        return f"--servo-args: {e}"
    return None


def _servo_options(servo_args: list[str] = (), max_steps: int | None = None) -> argparse.Namespace:
    """The controller's servo options (as `eyehand run controller` would take them), `servo_args` and
    the step cap (if given) set."""
    from services.controller.__main__ import add_uvs_arguments

    parser = argparse.ArgumentParser(prog="eyehand lab --servo-args", exit_on_error=False)
    add_uvs_arguments(parser)
    cap = [] if max_steps is None else ["--max-steps", str(max_steps)]
    ns, unknown = parser.parse_known_args([*cap, *servo_args])
    if unknown:
        raise ValueError(f"unrecognized {' '.join(unknown)}")
    return ns


def servo_settings(max_steps: int, servo_args: list[str] = ()):
    """The controller's own UVS settings, the step cap and `servo_args` (its servo options) set."""
    from services.controller.__main__ import uvs_settings_from_args

    return uvs_settings_from_args(_servo_options(servo_args, max_steps))


def servo_task_function(servo_args: list[str] = ()):
    """A fresh learned task function as `servo_args` name it (--learned-signal and its tolerances)."""
    from services.controller.servo import learned_task_function

    ns = _servo_options(servo_args)
    return learned_task_function(ns.learned_signal, level_tolerance=ns.level_tolerance, level_optimum=ns.level_optimum)


def _trials(runners: dict, robot: str, starts: int, max_steps: int, servo_args: list[str] = (),
            frames: Path | None = None) -> list[dict]:
    from services.controller.servo import run_servo
    from tools.eval.simrig import SimRig

    task = next(iter(runners.values())).metadata.get("task", "stack_blocks")
    settings = servo_settings(max_steps, servo_args)
    rows = []
    for seed in range(starts):
        rig = SimRig(robot=robot, task=task, seed=seed, cameras=tuple(runners), runners=runners)
        try:
            first = rig.capture(True)
            res = run_servo(rig, servo_task_function(servo_args), settings)
            last = rig.capture(True)
            rig.reward(last, last)  # leaves each camera's R(end -> goal) and object share in the rig
            gaps, shares = rig.last_to_goal, dict(rig.last_object_share)
            if frames is not None:
                frames.mkdir(parents=True, exist_ok=True)
                save_end_frames(frames / f"seed{seed}.png", runners, first.images, last.images)
        finally:
            rig.close()
        e = res.end
        rows.append({"seed": seed, "stop": res.stop_reason, "moves": res.moves, "j0_moves": res.j0_moves,
                     "probe_kinds": res.probe_kinds, "j0_time_s": res.j0_time_s,
                     "px": e.pixel_error, "cm": e.error_3d_m * 100, "start_cm": res.start.error_3d_m * 100,
                     "end_gap": None if gaps is None else {c: float(g.mean()) for c, g in
                                                           zip(runners, np.split(np.asarray(gaps), len(runners)), strict=True)},
                     "end_object_share": shares})
    return rows


def save_end_frames(path: Path, runners: dict, start: list[np.ndarray], end: list[np.ndarray]) -> None:
    """One PNG per trial, a row per camera: the start and end frames as the camera saw them, and the
    end as its model saw it (the prepared input, enlarged): where a trial stopped, and what the
    model was shown there."""
    import cv2

    rows = []
    for (cam, run), a, b in zip(runners.items(), start, end, strict=True):
        side = a.shape[0]
        prepared = np.moveaxis(run.prep(b), 0, -1)
        prepared = np.repeat(prepared, 3, axis=2) if prepared.shape[2] == 1 else prepared
        big = cv2.resize(prepared, (side, side), interpolation=cv2.INTER_NEAREST)
        row = np.concatenate([a, b, big], axis=1)
        cv2.putText(row, cam, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2)
        rows.append(row)
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate(rows, axis=0), cv2.COLOR_RGB2BGR))


def summarise(per_draw: list[dict]) -> dict:
    """Mean and worst over draws of the success counts (within 20 px, 1 cm, 2 cm) and field figures."""
    keys = ("px20", "cm1", "cm2")
    counts = {k: [d["counts"][k] for d in per_draw if "counts" in d] for k in keys}
    out = {k: {"mean": float(np.mean(v)), "worst": int(min(v))} for k, v in counts.items() if v}
    out["field_max_cm"] = {"mean": float(np.mean([d["field"]["max_offset_cm"] for d in per_draw])),
                           "worst": float(max(d["field"]["max_offset_cm"] for d in per_draw))}
    return out


def table(results: list[dict]) -> str:
    """Markdown: a row per recipe and draw (success counts, median end, field figures), then each recipe's
    mean and worst draw."""
    lines = ["| recipe | draw | < 20 px | < 1 cm | < 2 cm | median end | median moves | median probes | median J0 robot s "
             "| converged (false) | field max | above goal | toward |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for res in results:
        label = res["tag"] + (f" `{res['servo_args']}`" if res.get("servo_args") else "")
        for d in res["draws"]:
            f, c, t = d["field"], d.get("counts"), d.get("trials", [])
            n = c["n"] if c else 0
            cnt = [f"{c[k]}/{n}" for k in ("px20", "cm1", "cm2")] if c else ["-"] * 3
            med = (f"{np.median([x['cm'] for x in t]):.1f} cm", f"{np.median([x['moves'] for x in t]):.0f}") if t else ("-", "-")
            probes = f"{np.median([x['j0_moves'] for x in t]):.0f}" if t else "-"
            j0_s = [x["j0_time_s"] for x in t if "j0_time_s" in x]  # results of older runs lack it
            j0_cell = f"{np.median(j0_s):.1f}" if j0_s else "-"
            toward = "-" if f["toward_share"] is None else f"{f['toward_share']:.2f}"
            conv = [x for x in t if x.get("stop") == "converged"]
            false = sum(not judge(x["px"], x["cm"] / 100)["success_3d_2cm"] for x in conv)
            conv_cell = f"{len(conv)} ({false})" if t else "-"
            lines.append(f"| {label} | {Path(d['draw']).name} | {' | '.join(cnt)} | {med[0]} | {med[1]} | {probes} | {j0_cell} | {conv_cell} | "
                         f"{f['max_offset_cm']:.1f} cm | {f['above_goal_share'] * 100:.1f}% | {toward} |")
        s = res["summary"]
        if len(res["draws"]) > 1 and "cm2" in s:
            lines.append(f"| {label} | mean (worst) | {s['px20']['mean']:.1f} ({s['px20']['worst']}) | "
                         f"{s['cm1']['mean']:.1f} ({s['cm1']['worst']}) | {s['cm2']['mean']:.1f} ({s['cm2']['worst']}) | | | | | | "
                         f"{s['field_max_cm']['mean']:.1f} ({s['field_max_cm']['worst']:.1f}) cm | | |")
    return "\n".join(lines)


def start_distances_cm(robot: str, task: str, seeds) -> dict[int, float]:
    """How far each seeded start puts the object from its goal (results from before trials kept it)."""
    from services.scene import SceneSpec, World

    return {s: World(SceneSpec(robot=robot, task=task, seed=s)).errors().metric_m * 100 for s in seeds}


def by_start(results: list[dict], start_cm: dict[int, float] | None = None) -> str:
    """Markdown: per draw and seeded start, over every run given, successes within 2 cm, then the
    failures' stop reasons and median end, and whether they ended further out than they started.
    `start_cm`: seed -> start distance, for trials that did not record theirs."""
    cells: dict[tuple[str, int], list[dict]] = {}
    for res in results:
        for d in res["draws"]:
            for t in d.get("trials", []):
                cells.setdefault((Path(d["draw"]).name, t["seed"]), []).append(t)
    lines = ["| draw | start | start distance | within 2 cm | failures: stops | failures: median end | failures ending further out |",
             "|---|---|---|---|---|---|---|"]
    further = failed = 0
    for (draw, seed), ts in sorted(cells.items()):
        start = ts[0].get("start_cm", (start_cm or {}).get(seed))
        ok = [judge(t["px"], t["cm"] / 100)["success_3d_2cm"] for t in ts]
        bad = [t for t, o in zip(ts, ok, strict=True) if not o]
        stops: dict[str, int] = {}
        for t in bad:
            stops[t["stop"]] = stops.get(t["stop"], 0) + 1
        out = sum(t["cm"] > start for t in bad) if start is not None else None
        failed += len(bad)
        further += out or 0
        where = f"{np.median([t['cm'] for t in bad]):.1f} cm" if bad else "-"
        start_text = "-" if start is None else f"{start:.1f} cm"
        out_text = "-" if out is None or not bad else f"{out}/{len(bad)}"
        stop_text = ", ".join(f"{k} {v}" for k, v in sorted(stops.items())) or "-"
        lines.append(f"| {draw} | {seed} | {start_text} | {sum(ok)}/{len(ts)} | {stop_text} | {where} | {out_text} |")
    lines.append(f"\nFailures that ended further from the goal than they started: {further} of {failed}.")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.by_start:
        results = [json.loads(Path(p).read_text()) for p in args.draws]
        seeds = {t["seed"] for r in results for d in r["draws"] for t in d.get("trials", []) if "start_cm" not in t}
        robots = {r.get("robot", "arm6") for r in results}
        if len(robots) > 1:
            print(f"eyehand lab: --by-start compares starts of one robot, got {sorted(robots)}", file=sys.stderr)
            return 2
        print(by_start(results, start_distances_cm(robots.pop(), args.task, sorted(seeds)) if seeds else None))
        return 0
    if args.table:
        print(table([json.loads(Path(p).read_text()) for p in args.draws]))
        return 0
    from services.reward.model import EnsembleRunner, open_runner
    from tools.eval.pipeline import code_version
    from tools.train.field import field_cache_dir, field_check, format_field

    code = code_version()  # at the start: the code this run is, even if it outlives a commit
    cams = [c.strip() for c in args.cameras.split(",") if c.strip()]
    extra = shlex.split(args.train_args)
    problem = check_options(extra, shlex.split(args.servo_args), args.max_steps)
    if problem:  # before any training: a bad option would otherwise surface after minutes of work
        print(f"eyehand lab: {problem}", file=sys.stderr)
        return 2
    members = [t.strip() for t in args.ensemble.split(",") if t.strip()]
    missing = [str(p) for t in members for d in args.draws for c in cams
               if not (p := _model_path(args.out / t, d, c)).exists()]
    if missing:
        print(f"eyehand lab: --ensemble needs the models of earlier runs: {', '.join(missing[:3])} missing", file=sys.stderr)
        return 2
    out = args.out / args.tag
    out.mkdir(parents=True, exist_ok=True)
    per_draw = []
    for draw in args.draws:
        t0 = time.perf_counter()
        if members:
            models = {c: [_model_path(args.out / t, draw, c) for t in members] for c in cams}
            runners = {c: EnsembleRunner([open_runner(p, device="cpu") for p in ps])
                       for c, ps in models.items()}
        else:
            models = _train_pair(draw, cams, out, extra, reuse=args.reuse)
            runners = {c: open_runner(p, device="cpu") for c, p in models.items()}
        t_train = time.perf_counter() - t0
        field = field_check(runners, robot=args.robot, cache_dir=field_cache_dir())
        print(f"[{args.tag}] {draw.name}: {format_field(field)}", file=sys.stderr)
        row = {"draw": str(draw), "train_s": t_train, "field": field, "models": {c: str(p) if not members else [str(x) for x in p]
                                                                             for c, p in models.items()}}
        if args.trials:
            trials = _trials(runners, args.robot, args.starts, args.max_steps, shlex.split(args.servo_args),
                             frames=None if args.frames is None else args.frames / args.tag / draw.name)
            row["trials"] = trials
            ok = [judge(t["px"], t["cm"] / 100) for t in trials]
            row["counts"] = {"px20": sum(o["success_px"] for o in ok), "cm1": sum(o["success_3d"] for o in ok),
                             "cm2": sum(o["success_3d_2cm"] for o in ok), "n": len(trials)}
            c = row["counts"]
            print(f"[{args.tag}] {draw.name}: {c['px20']}/{c['n']} < 20 px, {c['cm1']}/{c['n']} < 1 cm, "
                  f"{c['cm2']}/{c['n']} < 2 cm; median end {np.median([t['cm'] for t in trials]):.1f} cm, "
                  f"median moves {np.median([t['moves'] for t in trials]):.0f}", file=sys.stderr)
        per_draw.append(row)
        # after every draw, so an interrupted run keeps the draws it finished
        result = {"tag": args.tag, "train_args": args.train_args, "servo_args": args.servo_args, "cameras": cams,
                  "ensemble": members,
                  "robot": args.robot,
                  "starts": args.starts, "max_steps": args.max_steps, "code": code,
                  "draws": per_draw, "summary": summarise(per_draw)}
        name = args.name or (None if args.robot == "arm6" else args.robot)
        path = out / ("result.json" if name is None else f"result-{name}.json")
        path.write_text(json.dumps(result, indent=2))
    print(json.dumps({"tag": args.tag, **result["summary"]}))
    print(f"results: {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m tools.lab", description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
