"""`eyehand run SERVICE ...`: the one way to start a service."""

from __future__ import annotations

import argparse
import importlib
import sys

from tools.cli import module_exists

SERVICES = {
    "router": "services.router",
    "robot-sim": "services.robot_sim",
    "camera": "services.camera",
    "reward": "services.reward",
    "controller": "services.controller",
}


def available() -> list[str]:
    return [name for name, pkg in SERVICES.items() if module_exists(f"{pkg}.__main__")]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("service", help=f"one of: {', '.join(SERVICES)}")
    parser.add_argument("service_args", nargs=argparse.REMAINDER, help="the service's own options (see eyehand run SERVICE --help)")


def run(args: argparse.Namespace) -> int:
    known = available()
    if args.service not in known:
        print(f"eyehand run: unknown service {args.service!r}; known services: {', '.join(known)}", file=sys.stderr)
        return 2
    module = importlib.import_module(f"{SERVICES[args.service]}.__main__")
    return int(module.main(args.service_args) or 0)
