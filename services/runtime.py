"""Shared process plumbing of services: run until SIGINT/SIGTERM, clear one-line errors."""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Callable

log = logging.getLogger("eyehand")


def run_until_signal(body: Callable[[threading.Event], int | None]) -> int:
    """Run `body(stop)` until a signal sets `stop`; its int result is the exit code (None: 0).
    A bad setting or file is one clear line and exit code 2."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        return int(body(stop) or 0)
    except (ValueError, FileNotFoundError) as exc:
        log.error("%s", exc)
        return 2
