"""`eyehand schemas export DIR`: one JSON Schema per message for clients in other languages."""

from __future__ import annotations

import argparse
from pathlib import Path

from schemas.export import export_all


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    exp = sub.add_parser("export", help="write <Message>.schema.json files into DIR")
    exp.add_argument("dir", type=Path)


def run(args: argparse.Namespace) -> int:
    paths = export_all(args.dir)
    for p in paths:
        print(p)
    return 0
