"""`eyehand bench train`: training samples per second and the time of a default training run.

Runs on generated demos (bare hand, stack_blocks, as the paper's 11) or on demos given with
--demos, with train's defaults unless told otherwise. Prints raw network throughput (forward+backward of
the task function at the chosen size) beside the end-to-end training time, so a slow run can
be told apart from a slow network.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--demos", nargs="+", default=None, help="demo videos or folders (default: generate)")
    parser.add_argument("--count", type=int, default=11, help="demos to generate (default 11, as the paper)")
    parser.add_argument("--task", default="stack_blocks", help="task of the generated demos")
    parser.add_argument("--carrier", default="hand", help="carrier of generated demos (hand|gripper-tool; default hand)")
    parser.add_argument("--size", type=int, default=None, help="network input size (default: train's)")
    parser.add_argument("--focus", default=None, help="train's --focus (default: train's, auto for generated demos)")
    parser.add_argument("--erase", type=int, default=None, help="train's --erase (default: train's, 2 for bare-hand demos)")
    parser.add_argument("--colour", choices=("gray", "rgb"), default="rgb")
    parser.add_argument("--epochs", type=int, default=None,
                        help="epochs of the timed run (default: train's, 10 shared among an ensemble's members)")
    parser.add_argument("--objective", choices=("paper", "ranking"), default="ranking")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--no-train", action="store_true", help="only the network throughput")


def _network_throughput(size: int, channels: int, device: str, seconds: float = 3.0) -> dict:
    import torch

    from services.reward.model import TaskFunction, resolve_device

    dev = resolve_device(device)
    out = {}
    for anti in (True, False):
        m = TaskFunction(3, channels, size, antisymmetric=anti).to(dev)
        opt = torch.optim.Adam(m.parameters())
        x = torch.randint(0, 256, (32, channels, size, size), dtype=torch.uint8, device=dev)
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds or n < 64:
            opt.zero_grad()
            m(x).mean().backward()
            opt.step()
            n += len(x)
        if dev.type == "cuda":
            torch.cuda.synchronize()
        out["antisymmetric" if anti else "plain"] = n / (time.perf_counter() - t0)
    return out


def _demo_paths(args, tmp: Path) -> tuple[list[Path], str]:
    if args.demos:
        from tools.train.dataset import find_demos

        return find_demos(args.demos), "given demos"
    from services.scene.demos import generate_demos

    paths = generate_demos(args.task, args.count, tmp, seed=0, carrier=args.carrier, jobs=os.cpu_count() or 1)
    return [Path(p) for p in paths], f"{args.count} generated {args.task} demos ({args.carrier})"


def bench_train(args: argparse.Namespace) -> int:
    import torch

    from tools.train.trainer import TrainSettings, train

    if args.threads:
        torch.set_num_threads(args.threads)
    args.size = args.size or TrainSettings().size
    channels = 1 if args.colour == "gray" else 3
    thr = _network_throughput(args.size, channels, args.device)
    print(
        f"network {args.size} px {args.colour}, batch 32, forward+backward: "
        f"antisymmetric {thr['antisymmetric']:.0f} samples/s, plain {thr['plain']:.0f} samples/s "
        f"(torch threads {torch.get_num_threads()})"
    )
    if args.no_train:
        return 0
    with tempfile.TemporaryDirectory(prefix="eyehand-bench-") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        paths, what = _demo_paths(args, tmp / "demos")
        t_demos = time.perf_counter() - t0
        settings = TrainSettings(
            task=args.task, size=args.size, colour=args.colour, epochs=args.epochs, objective=args.objective,
            device=args.device, cache_dir=tmp / "cache", threads=args.threads, focus=args.focus, erase=args.erase,
        )
        t1 = time.perf_counter()
        result = train(paths, tmp / "bench.safetensors", settings)
        total = time.perf_counter() - t1
        meta = json.loads(result.sidecar_path.read_text())
    focus = ", ".join("#" + "".join(f"{round(c * 255):02x}" for c in rgb) for rgb in meta["input"].get("focus") or []) or "off"
    print(
        f"training on {what}: {result.samples} samples x {result.epochs} epochs, "
        f"{result.samples_per_s:.0f} samples/s, optimisation {result.train_s:.1f} s, "
        f"{total:.1f} s (incl. preprocessing, diagnostics, writing); demos took {t_demos:.1f} s; "
        f"held-out ranking {result.metrics['rank_share']:.3f}; input {args.size} px, focus {focus}, "
        f"erase {meta['training']['erase']}",
    )
    return 0


def run(args: argparse.Namespace) -> int:
    return bench_train(args)


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="python -m tools.train.bench")
    add_arguments(p)
    sys.exit(run(p.parse_args()))
