"""Cache keys: what a cached artifact was made from (`digest`), and which code made it (`code_hash`:
a short hash of source files, so a change there, another engineer improving training say, is never
answered from a stale cache)."""

from __future__ import annotations

import functools
import hashlib
import json

from tools.processes import ROOT


def digest(ident, length: int) -> str:
    """A cache key: the first `length` hex digits of the SHA-256 of `ident` as sorted-key JSON."""
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:length]


@functools.cache
def code_hash(parts: tuple[str, ...]) -> str:
    """Hash of the .py files under each of `parts` (folders or files, relative to the repo root)."""
    h = hashlib.sha256()
    for part in parts:
        base = ROOT / part
        for f in sorted([base] if base.is_file() else base.rglob("*.py")):
            h.update(f.relative_to(ROOT).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:8]
