"""`eyehand bench TOPIC`: benchmarks that print ratios measured side by side in one run."""

from __future__ import annotations

import argparse
import importlib

from tools.cli import module_exists

TOPICS = {
    "bus": ("tools.bench_bus", "1 MB frame round trip and throughput: eyehand codec+helpers vs bare zenoh-python"),
    "train": ("tools.train.bench", "task-function training: samples per second and training time"),
    "loop": ("tools.bench_loop", "closed-loop step latency by section, and lockstep steps per second"),
    "fleet": ("tools.bench_fleet", "how many 30 fps rigs one reward service sustains"),
    "servo": ("tools.bench_servo", "servo trials in-process: moves, probes, J0 time, stops checked against ground truth"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="topic", required=True)
    for name, (module, help_text) in TOPICS.items():
        if not module_exists(module):
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        importlib.import_module(module).add_arguments(p)
        p.set_defaults(_bench_module=module)


def run(args: argparse.Namespace) -> int:
    return int(importlib.import_module(args._bench_module).run(args) or 0)
