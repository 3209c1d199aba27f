"""Demo sets and trained models for a plan, made once and cached by a hash of what decides them.

Both are made by the product's own CLIs (`eyehand demos generate`, `eyehand train`) in child
processes: the evaluation treats them as black boxes, exactly as a user would run them, and a
crash or a memory spike there cannot take the harness down. A folder counts as made only once
its `done.json` is written, so an interrupted run never leaves a half set that looks complete.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from tools.eval.plan import DemoSet, ModelSpec, Plan

ROOT = Path(__file__).resolve().parents[2]


class ArtifactError(RuntimeError):
    """Generating demos or training a model failed (the child's log says why)."""


# The code that decides a demo's pixels and a model's weights: a change there (another engineer
# improving training, say) must not be answered from a stale cache.
SCENE_CODE = ("services/scene",)
TRAIN_CODE = ("tools/train", "services/reward/model.py", "services/reward/preprocess.py")


@functools.cache
def code_hash(parts: tuple[str, ...]) -> str:
    h = hashlib.sha256()
    for part in parts:
        base = ROOT / part
        for f in sorted([base] if base.is_file() else base.rglob("*.py")):
            h.update(f.relative_to(ROOT).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:8]


def default_cache_dir() -> Path:
    base = os.environ.get("EYEHAND_CACHE")
    return (Path(base) if base else Path.home() / ".cache" / "eyehand") / "eval"


def _cli(args: list[str], log: Path, timeout_s: float) -> None:
    log.parent.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    with open(log, "w") as f:
        try:
            proc = subprocess.run([sys.executable, "-m", "tools.cli", *args], stdout=f, stderr=subprocess.STDOUT,
                                  cwd=ROOT, env=env, timeout=timeout_s)
        except subprocess.TimeoutExpired as exc:
            raise ArtifactError(f"`eyehand {' '.join(args[:2])}` ran over {timeout_s:.0f} s; log: {log}") from exc
    if proc.returncode != 0:
        tail = "".join(log.read_text(errors="replace").splitlines(keepends=True)[-15:])
        raise ArtifactError(f"`eyehand {' '.join(args)}` exited {proc.returncode}; log {log}:\n{tail}")


def demo_video(folder: Path, index: int, camera: str, codec: str = "mp4") -> Path:
    ext = ".mp4" if codec == "mp4" else ".avi"
    return folder / (f"demo_{index:03d}{ext}" if camera == "main" else f"demo_{index:03d}_{camera}{ext}")


def demos_dir(cache: Path, ds: DemoSet) -> Path:
    return cache / "demos" / f"{ds.key()}-{code_hash(SCENE_CODE)}"


def ensure_demos(cache: Path, ds: DemoSet, count: int, cameras: tuple[str, ...], timeout_s: float = 7200) -> Path:
    """The demo folder holding at least `count` demos rendered from `cameras` (main first)."""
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
    _cli(["demos", "generate", "--task", ds.task, "--count", str(count), "--out", str(folder), "--carrier", ds.carrier,
          "--seed", str(ds.seed), "--max-frames", str(ds.max_frames), "--size", str(ds.size), "--cameras", ",".join(cams),
          "--codec", ds.codec],
         folder.with_suffix(".log"), timeout_s)
    done.write_text(json.dumps({"count": count, "cameras": cams, "seconds": time.perf_counter() - t0,
                                "set": ds.model_dump(mode="json")}))
    return folder


def model_path(cache: Path, spec: ModelSpec) -> Path:
    return cache / "models" / f"{spec.key()}-{code_hash(SCENE_CODE + TRAIN_CODE)}" / "model.safetensors"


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
            "--holdout", "0", "--no-probe", "--no-progress-bar", *spec.train.cli_args()]
    if threads:
        args += ["--threads", str(threads)]
    _cli(args, path.parent / "train.log", timeout_s)
    (path.parent / "done.json").write_text(json.dumps({"spec": spec.model_dump(mode="json")}))
    return path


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
        for fut in [pool.submit(ensure_demos, cache, ds, n, cams) for ds, n, cams in needs.values()]:
            fut.result()
            bar.update()
        futs = {k: pool.submit(ensure_model, cache, m, threads) for k, m in models.items()}
        out = {}
        for k, fut in futs.items():
            out[k] = fut.result()
            bar.update()
        bar.close()
    return out
