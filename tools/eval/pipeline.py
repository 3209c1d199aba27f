"""One path from a plan to a report: artifacts (demos, models) -> runner (trials) -> results.json -> report.

`eyehand eval` (the paper's tables) and `eyehand demo` (a two-row plan) both go through `execute`,
so a demo's models are cached by the same keys as eval's (training code included) and its trials
run in the same harness.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path

from tqdm import tqdm

from tools.eval.plan import Plan, RowSpec


class PipelineError(RuntimeError):
    """Demos, training or a row's services failed (the message names the log)."""


def plan_json(plan: Plan) -> dict:
    """The plan as results.json keeps it: rows with their model keys and labels, tables, seeds."""
    rows = {}
    for k, r in plan.rows.items():
        d = r.model_dump(mode="json")
        d["model_keys"] = [m.key() for m in r.models]
        d["label"] = r.label()
        rows[k] = d
    return {"rows": rows, "tables": {t: [e.model_dump(mode="json") for e in es] for t, es in plan.tables.items()},
            "seeds": plan.seeds}


def code_version() -> dict:
    """Which code made the numbers: the commit, whether the tree had local changes, and the hashes the cache uses."""
    from tools.eval.artifacts import SCENE_CODE, TRAIN_CODE
    from tools.processes import ROOT
    from tools.provenance import code_hash

    def git(*a: str) -> str:
        try:
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True, timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    return {"commit": git("rev-parse", "HEAD"), "local_changes": bool(git("status", "--porcelain", "--untracked-files=no")),
            "scene_code": code_hash(SCENE_CODE), "train_code": code_hash(SCENE_CODE + TRAIN_CODE)}


def machine(jobs: int) -> dict:
    """What ran it: cores, the CPU's model name, the system and Python (timings are this machine's)."""
    cpu = platform.processor()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name")) or cpu
    except (OSError, StopIteration):
        pass
    return {"cpus": os.cpu_count(), "jobs": jobs, "cpu": cpu, "system": platform.platform(),
            "python": platform.python_version()}


def command_line(name: str) -> str:
    """How this process was started, as `eyehand NAME ...` (through the CLI or the module)."""
    args = sys.argv[2:] if sys.argv[1:2] == [name] else sys.argv[1:]
    return f"eyehand {name} " + " ".join(shlex.quote(a) for a in args)


def row_fields(plan: Plan, model_paths: dict[str, Path], cache: Path, progress: bool = True) -> dict[str, dict]:
    """The field check (tools.train.field) of every learned row's models, together over its cameras, on its
    scene; cached by the models and the scene, so reruns cost nothing."""
    from services.reward.model import open_runner
    from tools.eval.artifacts import row_field_path
    from tools.train.field import field_check

    out = {}
    learned = [(k, r) for k, r in plan.rows.items() if r.controller == "learned" and r.models]
    for key, row in tqdm(learned, desc="field checks", unit="row", disable=not progress or not learned):
        path = row_field_path(cache, row)
        if path.exists():
            out[key] = json.loads(path.read_text())
            continue
        runners = {m.camera: open_runner(model_paths[m.key()], device="cpu") for m in row.models}
        out[key] = field_check(runners, row.task, robot=row.robot, variation=row.variation, cache_dir=cache / "field-views")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(out[key]))
    return out


def execute(plan: Plan, cache: Path, out: Path, *, jobs: int = 1, progress: bool = True, trial_timeout_s: float = 600.0,
            rerun: bool = False, **meta) -> dict:
    """Make the plan's demos and models (cached), run its trials, write OUT/results.json; the results.

    Rows an earlier run of the same code finished (an interrupted run, say) are taken from the cache
    unless `rerun`. `meta` (command, settings, quick, notes, ...) goes into results.json as it is."""
    from services.scene.render import render_on_one_core
    from tools.eval.artifacts import ArtifactError, demo_video, demos_dir, model_info, prepare, trained_models
    from tools.eval.report import dump_results
    from tools.eval.runner import EvalError, RowCache, run_plan
    from tools.processes import keep_freed_memory

    # demo sets, rows (two cameras each) and field checks render side by side, `jobs` at a time
    render_on_one_core()
    keep_freed_memory()  # for the trainings and the services this run starts
    started = datetime.now(UTC).isoformat(timespec="seconds")
    code = code_version()  # at the start: a run that outlives a commit is still the code it started with
    t0 = time.perf_counter()
    # what the cache already held: the run's time is only a from-scratch time when both are 0
    reused_models = len(trained_models(plan, cache))
    reused_demos = sum((demos_dir(cache, ds) / "done.json").exists() for ds, _, _ in plan.demo_needs().values())
    try:
        model_paths = prepare(plan, cache, jobs=jobs, progress=progress)
    except ArtifactError as e:
        raise PipelineError(str(e)) from e
    t_prep = time.perf_counter() - t0

    def goal_images(row: RowSpec) -> list[Path]:
        if row.goal_demos is None:
            return []
        return [demo_video(demos_dir(cache, row.goal_demos), 0, c, row.goal_demos.codec) for c in row.cameras]

    out.mkdir(parents=True, exist_ok=True)
    frames_dir = out / "figures" / "frames"
    if frames_dir.exists():  # thumbnails of an earlier run would be orphans
        for f in frames_dir.glob("*.jpg"):
            f.unlink()
    run_id = time.strftime("%Y%m%d-%H%M%S")
    rows = RowCache(cache / "rows", plan.seeds, trial_timeout_s, model_paths)
    # The field checks only feed the report: they run beside the trials (lockstep trials do not
    # depend on the machine's load), on the core a finished row leaves free.
    with ThreadPoolExecutor(max_workers=1) as side:
        fields_done = side.submit(row_fields, plan, model_paths, cache, progress=False)
        try:
            trials = run_plan(plan, model_paths, cache / "logs" / run_id, frames_dir, jobs=jobs, progress=progress,
                              trial_timeout_s=trial_timeout_s, goal_images=goal_images,
                              row_cache=None if rerun else rows)
        except EvalError as e:
            raise PipelineError(str(e)) from e
        fields = fields_done.result()
    wall = time.perf_counter() - t0
    for t in trials:
        for k, p in t.frames.items():
            t.frames[k] = Path(p).resolve().relative_to(out.resolve()).as_posix()
    results = {
        **meta, "started": started, "wall_s": wall, "prepare_s": t_prep, "trials_s": wall - t_prep,
        "machine": machine(jobs), "plan": plan_json(plan),
        "models": {k: model_info(p) for k, p in model_paths.items()},
        "fields": fields, "reused_rows": len(rows.reused),
        "reused_models": reused_models, "reused_demo_sets": reused_demos, "demo_sets": len(plan.demo_needs()),
        "service_logs": str(cache / "logs" / run_id), "code": code,
        "trials": [t.to_json() for t in trials],
    }
    results.setdefault("notes", [])
    dump_results(results, out / "results.json")
    return results
