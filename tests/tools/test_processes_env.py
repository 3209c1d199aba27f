"""The environment eyehand's child processes get (tools.processes)."""

import os
import subprocess
import sys

from tools.processes import KEEP_FREED_MEMORY, child_env, keep_freed_memory


def test_children_keep_freed_memory_once_asked_and_a_set_value_wins(monkeypatch):
    for name in KEEP_FREED_MEMORY:  # set then removed: monkeypatch puts back what was there before
        monkeypatch.setenv(name, "")
        monkeypatch.delenv(name)
    assert not set(KEEP_FREED_MEMORY) & set(child_env())
    monkeypatch.setenv("MALLOC_TOP_PAD_", "4096")  # the user's own
    keep_freed_memory()
    env = child_env()
    assert env["MALLOC_TOP_PAD_"] == "4096"
    assert env["MALLOC_MMAP_THRESHOLD_"] == KEEP_FREED_MEMORY["MALLOC_MMAP_THRESHOLD_"]
    # glibc takes them: a child with them set starts and allocates as usual
    code = "import numpy as np; a = [np.ones(4 << 20) for _ in range(8)]; print(sum(x.sum() for x in a))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60, check=True)
    assert float(out.stdout) == 8 * (4 << 20)
    assert os.environ["MALLOC_TRIM_THRESHOLD_"] == KEEP_FREED_MEMORY["MALLOC_TRIM_THRESHOLD_"]
