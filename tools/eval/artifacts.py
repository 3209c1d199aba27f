"""Demo sets and trained models for a plan, made once and cached by a hash of what decides them.

Both are made by the product's own CLIs (`eyehand demos generate`, `eyehand train`) in child
processes (the trainings forked from a server that imported torch once): the evaluation treats
them as black boxes, exactly as a user would run them, and a crash or a memory spike there cannot
take the harness down. A folder counts as made only once its `done.json` is written, so an
interrupted run never leaves a half set that looks complete.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from tools.eval.plan import DemoSet, ModelSpec, Plan, RowSpec
from tools.processes import run_cli, run_cli_forked
from tools.provenance import code_hash, digest


class ArtifactError(RuntimeError):
    """Generating demos or training a model failed (the child's log says why)."""


# The code that decides a demo's pixels and a model's weights: a change there (another engineer
# improving training, say) must not be answered from a stale cache.
SCENE_CODE = ("services/scene",)
TRAIN_CODE = ("tools/train", "services/reward/model.py", "services/reward/preprocess.py")


def default_cache_dir() -> Path:
    base = os.environ.get("EYEHAND_CACHE")
    return (Path(base) if base else Path.home() / ".cache" / "eyehand") / "eval"


def _cli(args: list[str], log: Path, timeout_s: float, run=run_cli) -> None:
    try:
        code = run(args, log, timeout_s)
    except subprocess.TimeoutExpired as exc:
        raise ArtifactError(f"`eyehand {' '.join(args[:2])}` ran over {timeout_s:.0f} s; log: {log}") from exc
    if code != 0:
        tail = "".join(log.read_text(errors="replace").splitlines(keepends=True)[-15:])
        raise ArtifactError(f"`eyehand {' '.join(args)}` exited {code}; log {log}:\n{tail}")


def demo_video(folder: Path, index: int, camera: str, codec: str = "mp4") -> Path:
    ext = ".mp4" if codec == "mp4" else ".avi"
    return folder / (f"demo_{index:03d}{ext}" if camera == "main" else f"demo_{index:03d}_{camera}{ext}")


def demos_dir(cache: Path, ds: DemoSet) -> Path:
    return cache / "demos" / f"{ds.key()}-{code_hash(SCENE_CODE)}"


def demos_args(ds: DemoSet, count: int, folder: Path, cameras: list[str]) -> list[str]:
    """The `eyehand demos generate` arguments of a demo set (cameras: main first)."""
    args = ["demos", "generate", "--task", ds.task, "--count", str(count), "--out", str(folder), "--carrier", ds.carrier,
            "--seed", str(ds.seed), "--max-frames", str(ds.max_frames), "--size", str(ds.size), "--cameras",
            ",".join(cameras), "--codec", ds.codec]
    if ds.hide_carrier:
        args.append("--hide-carrier")
    if ds.hide_scene:
        args.append("--hide-scene")
    return args


def ensure_demos(cache: Path, ds: DemoSet, count: int, cameras: tuple[str, ...], timeout_s: float = 7200,
                 render_jobs: int = 1) -> Path:
    """The demo folder holding at least `count` demos rendered from `cameras` (main first), `render_jobs`
    demos at a time."""
    folder = demos_dir(cache, ds)
    done = folder / "done.json"
    if done.exists():
        info = json.loads(done.read_text())
        if info["count"] >= count and set(cameras) <= set(info["cameras"]):
            return folder
        count, cameras = max(count, info["count"]), tuple(dict.fromkeys([*info["cameras"], *cameras]))
        done.unlink()
    cams = ["main", *[c for c in cameras if c != "main"]]
    t0 = time.perf_counter()
    _cli([*demos_args(ds, count, folder, cams), "--jobs", str(render_jobs)], folder.with_suffix(".log"), timeout_s)
    done.write_text(json.dumps({"count": count, "cameras": cams, "seconds": time.perf_counter() - t0,
                                "set": ds.model_dump(mode="json")}))
    return folder


def model_path(cache: Path, spec: ModelSpec) -> Path:
    return cache / "models" / f"{spec.key()}-{code_hash(SCENE_CODE + TRAIN_CODE)}" / "model.safetensors"


def trained_models(plan: Plan, cache: Path) -> dict[str, Path]:
    """Model key -> path of the plan's models the cache holds whole (their done.json written)."""
    paths = {k: model_path(cache, m) for k, m in plan.models().items()}
    return {k: p for k, p in paths.items() if (p.parent / "done.json").exists()}


def ensure_model(cache: Path, spec: ModelSpec, threads: int | None = None, timeout_s: float = 7200) -> Path:
    """The trained model of `spec` (its sidecar MODEL.json and MODEL.curve.png beside it)."""
    path = model_path(cache, spec)
    if (path.parent / "done.json").exists():
        return path
    folder = demos_dir(cache, spec.demos)
    videos = [demo_video(folder, i, spec.camera, spec.demos.codec) for i in range(spec.count)]
    missing = [v for v in videos if not v.exists()]
    if missing:
        raise ArtifactError(f"model {spec.key()} needs demo videos that are not there: {missing[:3]}")
    args = ["train", *map(str, videos), "--task", spec.demos.task, "--out", str(path), "--d", str(spec.d),
            "--holdout", "0", "--no-probe", "--no-field", "--no-progress-bar", *spec.train.cli_args()]
    if threads:
        args += ["--threads", str(threads)]
    # forked from a server that imported torch and the trainer once: a few seconds less per model
    _cli(args, path.parent / "train.log", timeout_s, run=run_cli_forked)
    (path.parent / "done.json").write_text(json.dumps({"spec": spec.model_dump(mode="json")}))
    return path


def row_field_path(cache: Path, row: RowSpec) -> Path:
    """Where a learned row's field check (over its cameras, on its scene) is kept."""
    ident = [[m.key() for m in row.models], row.task, row.variation, code_hash(SCENE_CODE + TRAIN_CODE)]
    if row.robot != "arm6":  # arm6's checks keep the keys they had before rows named their robot
        ident.append(row.robot)
    return cache / "fields" / f"{digest(ident, 16)}.json"


def model_info(path: Path) -> dict:
    """Training time, epochs, samples and held-in diagnostics from the model's sidecar."""
    side = json.loads(Path(str(path) + ".json").read_text())
    tr = side.get("training", {})
    metrics = side.get("metrics", {})
    return {"train_time_s": tr.get("train_time_s"), "total_time_s": tr.get("total_time_s"), "epochs": tr.get("epochs"),
            "samples": tr.get("samples"), "stopped_by_time_budget": tr.get("stopped_by_time_budget"),
            "samples_per_s": tr.get("samples_per_s"), "rank_share": metrics.get("rank_share"), "final_cost": side.get("final_cost"),
            "curve": str(path.with_name(path.name.removesuffix(".safetensors") + ".curve.png"))}


def prepare(plan: Plan, cache: Path, jobs: int = 1, progress: bool = True) -> dict[str, Path]:
    """Make every demo set and model the plan needs (cached); returns model key -> path."""
    from tqdm import tqdm

    needs = plan.demo_needs()
    models = plan.models()
    threads = 1 if jobs > 1 else None
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        bar = tqdm(total=len(needs) + len(models), desc="demos+models", disable=not progress, file=sys.stderr)
        # the cores not taken by other demo sets render this set's demos side by side
        render_jobs = max(1, (os.cpu_count() or 1) // max(1, min(jobs, len(needs))))
        for fut in [pool.submit(ensure_demos, cache, ds, n, cams, render_jobs=render_jobs) for ds, n, cams in needs.values()]:
            fut.result()
            bar.update()
        # the longest first, so that the last models to finish are short ones and no core idles long
        by_cost = sorted(models.items(), key=lambda km: -train_cost_s(km[1]))
        futs = {k: pool.submit(ensure_model, cache, m, threads) for k, m in by_cost}
        out = {}
        for k, fut in futs.items():
            out[k] = fut.result()
            bar.update()
        bar.close()
    return out


# Measured on the 2-core development machine (see the report's timing line); used by --dry-run.
COST_DEMO_S_PER_FRAME = 0.011  # one camera, 580 px, no shadows, incl. video encoding (a hidden carrier or scene alike)
COST_TRAIN_S_PER_FRAME_EPOCH = 0.0059  # frames x epochs, trainer defaults (112 px, progress ranking), 1 thread, two at a time
DEMO_FRAMES = 90  # a rendered demo's typical length: demos end when the task is done, before max_frames
# per trial and camera at 60 max servo steps, two rows and the field checks at a time: the rows' mean (moves vary)
COST_TRIAL_S = {"engineered": 0.6, "learned": 2.0}
COST_ROW_START_S = 5.0
COST_FIELD_ROW_S = 6.0  # a learned row's field check (two cameras; a scene's views rendered once); beside the trials


def _members(train_args: tuple[str, ...]) -> int:
    """Models one `eyehand train` trains: an ensemble's members (--ensemble R1,R2 or --ensemble=R1,R2), else 1."""
    for i, a in enumerate(train_args):
        value = a.split("=", 1)[1] if a.startswith("--ensemble=") else (
            train_args[i + 1] if a == "--ensemble" and i + 1 < len(train_args) else None)
        if value is not None and value != "off":
            return len(value.split(","))
    return 1


def train_cost_s(m: ModelSpec) -> float:
    """A model's rough training time on one core (frames x epochs at the measured cost per frame and epoch)."""
    from tools.train.trainer import DEFAULT_EPOCHS

    # default epochs are shared among an ensemble's members: about one model's time; explicit ones are per member
    members = _members(m.train.extra) if m.train.epochs or "--epochs" in " ".join(m.train.extra) else 1
    return (m.count * min(m.demos.max_frames, DEMO_FRAMES) * (m.train.epochs or DEFAULT_EPOCHS)
            * COST_TRAIN_S_PER_FRAME_EPOCH * members)


def estimate_s(plan: Plan, cache: Path, jobs: int, trial_timeout_s: float = 600.0) -> dict[str, float]:
    """A rough time estimate from per-unit costs measured here; cached demos, models and rows cost nothing."""
    from tools.eval.runner import RowCache

    demos = 0.0
    for ds, n, cams in plan.demo_needs().values():  # each draw its own set; its counts share it
        done = demos_dir(cache, ds) / "done.json"
        info = json.loads(done.read_text()) if done.exists() else {"count": 0, "cameras": []}
        if info["count"] < n or not set(cams) <= set(info["cameras"]):  # then the whole set is rendered again
            rendered = {"main"} | set(cams) | set(info["cameras"])  # ensure_demos always renders main
            demos += max(n, info["count"]) * len(rendered) * min(ds.max_frames, DEMO_FRAMES) * COST_DEMO_S_PER_FRAME
    trained = trained_models(plan, cache)
    # one model per camera (plan.models), each trained on its own camera's videos
    train = sum(train_cost_s(m) for k, m in plan.models().items() if k not in trained)
    rows = RowCache(cache / "rows", plan.seeds, trial_timeout_s, trained)
    trials = sum(COST_ROW_START_S + len(plan.seeds) * COST_TRIAL_S[r.controller] * len(r.cameras) * r.max_steps / 60
                 for r in plan.rows.values()
                 if not (all(m.key() in trained for m in r.models) and (rows.folder(r) / "trials.json").exists()))
    par = max(1.0, min(jobs, 2) * 0.75)  # two jobs on two cores: ~1.5x, not 2x
    fields = COST_FIELD_ROW_S * sum(r.controller == "learned" and bool(r.models) and not row_field_path(cache, r).exists()
                                    for r in plan.rows.values())
    return {"demos_s": demos / par, "train_s": train / par, "fields_s": fields, "trials_s": trials / par}
