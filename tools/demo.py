"""`eyehand demo` (= `make demo`): the whole pipeline on this machine, no GPU, no server.

1. render demonstration videos (cached), 2. learn the task function from them (cached),
3. start robot-sim, camera, reward and controller as separate processes on a private loopback
bus, 4. run a few stack_blocks trials with the learned and the engineered controller,
5. print a table and write a report folder (last frames, execution curves, summary.json).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

from tools.trials import ROOT, ServiceStack, Trial

CACHE = ROOT / "cache" / "demo"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default="stack_blocks", help="task (default: %(default)s)")
    parser.add_argument("--demos", type=int, default=60,
                        help="number of demonstrations (default %(default)s: measured 9/10 within 2 cm with the other defaults; "
                             "the paper used 11)")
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
                        help="training time budget in seconds per model (default 0: none, all 10 epochs)")
    parser.add_argument("--step", choices=["transpose", "pinv"], default="transpose", help="UVS step rule")
    parser.add_argument("--max-steps", type=int, default=60,
                        help="servo steps per learned trial at most (default %(default)s, as eyehand eval)")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "demo", help="report folder root")
    parser.add_argument("--fresh", action="store_true", help="ignore cached demos and model")
    parser.add_argument("--cache-dir", type=Path, default=CACHE, help="where demos and models are kept (default: %(default)s)")


def _key(**kw) -> str:
    return hashlib.sha256(json.dumps(kw, sort_keys=True).encode()).hexdigest()[:12]


def _video_pattern(index: str, camera: str, cameras: tuple[str, ...]) -> str:
    """Glob of demo videos (.mp4 or .avi) of one camera: demo_XXX.* for the first, demo_XXX_<cam>.* else."""
    return f"demo_{index}.*[4i]" if camera == cameras[0] else f"demo_{index}_{camera}.*[4i]"


def prepare_models(task: str, demos: int, carrier: str, budget: float, fresh: bool, codec: str = "mp4",
                   cache: Path = CACHE, cameras: tuple[str, ...] = ("main",), focus: str = "off",
                   erase: int = 0) -> tuple[Path, dict[str, Path]]:
    """Demos and one model per camera, from the cache when the same settings made them before."""
    from services.scene.demos import generate_demos
    from tools.train.trainer import TrainSettings, train

    views = "" if cameras == ("main",) else "-" + "+".join(cameras)
    demo_dir = cache / (f"demos-{task}-{carrier}-{demos}" + ("" if codec == "mp4" else f"-{codec}") + views)
    if fresh or not (demo_dir / "done").exists():
        print(f"[1/4] rendering {demos} {carrier} demonstrations of {task} ({', '.join(cameras)}) -> {demo_dir}", flush=True)
        generate_demos(task, demos, demo_dir, seed=1, carrier=carrier, codec=codec, camera=list(cameras))
        (demo_dir / "done").write_text("ok\n")
    else:
        print(f"[1/4] demonstrations: cached in {demo_dir}", flush=True)
    settings = TrainSettings(task=task, time_budget=budget or None, focus=focus, erase=erase)  # budget 0: none
    models = {}
    for cam in cameras:
        key = _key(task=task, demos=demos, carrier=carrier, codec=codec, camera=cam,
                   settings=settings.model_dump(mode="json"))
        model = cache / f"model-{cam}-{key}.safetensors"
        videos = sorted(demo_dir.glob(_video_pattern("???", cam, cameras)))
        if fresh or not model.exists():
            print(f"[2/4] learning the task function for camera {cam} (budget {budget:.0f} s) -> {model}", flush=True)
            train(videos, model, settings.model_copy(update={"probe": cam == "main"}))
        else:
            print(f"[2/4] task function for camera {cam}: cached {model}", flush=True)
        models[cam] = model
    return demo_dir, models


def write_report(out: Path, trials: list[Trial], meta: dict) -> Path:
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    for t in trials:
        for name, img in (("first", t.first_frame), ("last", t.last_frame)):
            if img is not None:
                cv2.imwrite(str(out / f"{t.controller}-seed{t.seed}-{name}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for t in trials:
        steps = range(len(t.curve))
        errs = [c["pixel_error"] for c in t.curve]
        axes[0 if t.controller == "learned" else 1].plot(steps, errs, label=f"seed {t.seed}")
        if t.controller == "learned":
            ax2 = axes[0].twinx() if not hasattr(axes[0], "_twin") else axes[0]._twin
            axes[0]._twin = ax2
            ax2.plot(steps, [c["accumulated_reward"] for c in t.curve], "--", alpha=0.6)
            ax2.set_ylabel("accumulated reward (dashed)")
    for ax, title in zip(axes, ("learned task function", "engineered baseline"), strict=True):
        ax.axhline(20, color="k", lw=0.8, ls=":")
        ax.set(title=f"{title}: execution curves", xlabel="move (probes and steps)", ylabel="pixel error (580 px image)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "execution_curves.png", dpi=110)
    plt.close(fig)
    (out / "summary.json").write_text(json.dumps({"meta": meta, "trials": [
        {"controller": t.controller, "seed": t.seed, **t.summary, "success_px": t.success_px(), "success_3d": t.success_3d(),
         "success_3d_2cm": t.success_3d(0.02), "curve": t.curve} for t in trials]}, indent=2))
    lines = ["# eyehand demo", "", f"task {meta['task']}, {meta['demos']} {meta['carrier']} demos, model `{meta['model']}`", "",
             table(trials), "", "![execution curves](execution_curves.png)", ""]
    (out / "report.md").write_text("\n".join(lines))
    return out


def table(trials: list[Trial]) -> str:
    rows = ["| controller | seed | stop | steps | J0 moves | J0 time s | px start -> end | 3D cm | < 20 px | < 1 cm | < 2 cm |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for t in trials:
        s = t.summary
        px0, px = s.get("start_pixel_error"), s.get("pixel_error")
        e3 = s.get("error_3d_m")
        rows.append(f"| {t.controller} | {t.seed} | {s.get('stop_reason')} | {s.get('steps', '-')} | {s.get('j0_moves', '-')} | "
                    f"{s.get('j0_time_s', 0):.1f} | {_f(px0)} -> {_f(px)} | {_f(None if e3 is None else 100 * e3)} | "
                    f"{'yes' if t.success_px() else 'no'} | {'yes' if t.success_3d() else 'no'} | {'yes' if t.success_3d(0.02) else 'no'} |")
    for ctl in sorted({t.controller for t in trials}):
        ts = [t for t in trials if t.controller == ctl]
        rows.append(f"| **{ctl}** | | | | | | | | **{sum(t.success_px() for t in ts)}/{len(ts)}** | "
                    f"**{sum(t.success_3d() for t in ts)}/{len(ts)}** | **{sum(t.success_3d(0.02) for t in ts)}/{len(ts)}** |")
    return "\n".join(rows)


def _f(x) -> str:
    return "-" if x is None else f"{x:.1f}"


def run(args: argparse.Namespace) -> int:
    t0 = time.monotonic()
    demo_dir, models = prepare_models(args.task, args.demos, args.carrier, args.train_budget, args.fresh, args.codec,
                                      args.cache_dir, args.cameras, args.focus, args.erase)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = args.out / stamp
    print("[3/4] starting robot-sim, camera, reward and controller as separate processes", flush=True)
    trials: list[Trial] = []
    seeds = [100 + i for i in range(args.trials)]
    goal_videos = [str(next(demo_dir.glob(_video_pattern("000", c, args.cameras)))) for c in args.cameras]
    with ServiceStack(out / "logs", task=args.task, model=models, rig="demo", cameras=args.cameras) as stack:
        for tf, extra in (("learned", ["--step", args.step, "--max-steps", str(args.max_steps)]),
                          ("engineered", [a for g in goal_videos for a in ("--goal-image", g)])):
            stack.use_controller(tf, *extra)
            for seed in seeds:
                print(f"[4/4] {tf} trial seed {seed} ...", end=" ", flush=True)
                trial = stack.run_trial(seed)
                trials.append(trial)
                s = trial.summary
                print(f"{s.get('stop_reason')}: {_f(s.get('pixel_error'))} px, {_f(None if s.get('error_3d_m') is None else 100 * s['error_3d_m'])} cm",
                      flush=True)
    meta = {"task": args.task, "demos": args.demos, "carrier": args.carrier, "codec": args.codec,
            "cameras": list(args.cameras), "focus": args.focus, "erase": args.erase, "model": ", ".join(f"{c}={m}" for c, m in models.items()), "step": args.step,
            "max_steps": args.max_steps,
            "total_s": time.monotonic() - t0}
    write_report(out, trials, meta)
    print()
    print(table(trials))
    print(f"\nreport: {out / 'report.md'}  (total {time.monotonic() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    add_arguments(p)
    sys.exit(run(p.parse_args()))
