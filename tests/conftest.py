import os
import socket
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def free_port() -> int:
    """A loopback TCP port nobody listens on right now, for a private test bus."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def eyehand_cmd() -> list[str]:
    """The CLI as a subprocess command (same interpreter as the tests)."""
    return [sys.executable, "-m", "tools.cli"]


@pytest.fixture
def procs(free_port, tmp_path):
    """Services as OS processes on a private bus; `procs.port`, `procs.rig`; logs under tmp_path."""
    from procs import Procs

    p = Procs(free_port, "test", tmp_path)
    yield p
    p.stop_all()
