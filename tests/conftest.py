import os
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def free_port() -> int:
    """A loopback TCP port nobody listens on right now, for a private test bus."""
    from services.bus import free_loopback_port

    return free_loopback_port()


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


@pytest.fixture
def model_file(tmp_path):
    """A real (untrained, seeded) 32 px task-function model file: service plumbing tests."""
    import torch

    from services.reward.model import TaskFunction, save_model

    torch.manual_seed(0)
    path = tmp_path / "tiny.safetensors"
    save_model(path, TaskFunction(d=3, in_channels=3, size=32),
               {"task": "stack_blocks", "input": {"size": 32, "colour": "rgb", "crop": None, "gap": 2}})
    return path
