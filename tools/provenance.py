"""Which code made a cached artifact: a short hash of source files, so a change there (another
engineer improving training, say) is never answered from a stale cache."""

from __future__ import annotations

import functools
import hashlib

from tools.processes import ROOT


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
