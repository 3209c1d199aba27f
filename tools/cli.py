"""`eyehand`: one entry point for every service and tool.

Commands are imported only when run, so `eyehand --help` stays fast (no torch/mujoco import).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import os
import sys

# name -> (module exposing add_arguments/run, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("tools.run", "start one service: router, robot-sim, camera, reward, controller"),
    "monitor": ("tools.monitor", "live table of the keys on the bus: type, rate, seq, age, size, rejects"),
    "schemas": ("tools.schemas_cmd", "export the JSON Schema of every bus message"),
    "bench": ("tools.bench", "benchmarks: bus, train, loop (ratios measured side by side)"),
}


def module_exists(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:  # a parent package is missing
        return False


def _optional_commands() -> None:
    """Commands whose modules land in their own packages; listed only when present."""
    extra = {
        "demos": ("tools.demos", "generate, record and look at demonstration videos"),
        "scenes": ("tools.scenes", "snapshot every task and variation to PNG"),
        "train": ("tools.train.cli", "learn a task function from demonstration videos (InMaxEnt IRL)"),
        "inspect": ("tools.inspect", "draw a model's reward for small moves around a place (paper Fig. 2B)"),
        "lab": ("tools.lab", "research loop: train per camera on demo draws, field check, in-process seeded trials"),
        "eval": ("tools.eval", "run seeded trials through the services and write the report"),
        "demo": ("tools.demo", "the whole pipeline on this machine: demos, training, closed loop, report"),
        "up": ("tools.up", "start and supervise the services of a stack file"),
        "record": ("tools.record", "record a key expression to an MCAP file"),
        "replay": ("tools.replay", "replay an MCAP recording onto the bus"),
        "export": ("tools.export", "convert an MCAP recording to another profile (foxglove: JSON and RawImage)"),
        "view": ("tools.view", "live web view of frames with rewards and controller state"),
    }
    for name, (module, help_text) in extra.items():
        if module_exists(module):
            COMMANDS.setdefault(name, (module, help_text))


def build_parser() -> argparse.ArgumentParser:
    _optional_commands()
    parser = argparse.ArgumentParser(
        prog="eyehand",
        description="Robot eye-hand coordination learned by watching demonstrations: "
        "learn a task function from videos, then servo a robot with it (uncalibrated visual servoing).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text, add_help=False)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname).1s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
    )
    if not args.command:
        parser.print_help()
        return 0
    module = importlib.import_module(args._module)
    sub = argparse.ArgumentParser(prog=f"eyehand {args.command}", description=COMMANDS[args.command][1])
    module.add_arguments(sub)
    sub_args = sub.parse_args(rest)
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        return int(module.run(sub_args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
