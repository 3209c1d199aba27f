"""Start eyehand services as real OS processes on a private loopback bus, and clean up (tools.processes)."""

from __future__ import annotations

from services.runtime import wait_until
from tools.processes import Processes


class Procs(Processes):
    def __init__(self, port: int, rig: str, log_dir):
        super().__init__(log_dir, port=port, rig=rig)


def wait_for(pred, timeout: float = 10.0, step: float = 0.05) -> bool:
    return wait_until(pred, timeout, step=step)
