"""Shared process plumbing of services: run until SIGINT/SIGTERM, clear one-line errors."""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable

log = logging.getLogger("eyehand")


def stop_on_signals(stop: threading.Event | None = None, on_again: Callable[[], None] | None = None,
                    signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> threading.Event:
    """An Event that SIGINT/SIGTERM set, safely: the handler never touches the Event itself.

    Python runs handlers in the main thread between bytecodes; a handler calling `stop.set()` while
    the main thread is inside `stop.wait()` and holds the Event's lock deadlocks the process (seen:
    a router that never exited after SIGTERM, its stack ending in Event.set inside Event.wait). So
    the handler only records the signal (list.append takes no Python lock) and a watcher thread sets
    the Event. `on_again` runs (in the watcher) for each further signal, e.g. to hurry a shutdown."""
    stop = stop or threading.Event()
    received: list[int] = []

    def watch() -> None:
        seen = 0
        while True:
            if len(received) > seen:
                if seen and on_again is not None:
                    on_again()
                seen = len(received)
                stop.set()
                if on_again is None:
                    return
            time.sleep(0.05)

    for sig in signals:
        signal.signal(sig, lambda signum, _frame: received.append(signum))
    threading.Thread(target=watch, name="signal-watch", daemon=True).start()
    return stop


def run_until_signal(body: Callable[[threading.Event], int | None]) -> int:
    """Run `body(stop)` until a signal sets `stop`; its int result is the exit code (None: 0).
    A bad setting or file is one clear line and exit code 2."""
    stop = stop_on_signals()
    try:
        return int(body(stop) or 0)
    except (ValueError, FileNotFoundError) as exc:
        log.error("%s", exc)
        return 2


def wait_until(pred: Callable[[], object], timeout: float, *, check: Callable[[], None] | None = None,
               sleep: Callable[[float], object] = time.sleep, step: float = 0.05) -> bool:
    """True as soon as `pred()` is true, False once `timeout` seconds pass without it.

    Between tries `check()` may raise to give up early (a child process that died), and
    `sleep(s)` waits: pass a held Condition's `wait` to wake on `notify` instead of polling."""
    end = time.monotonic() + timeout
    while True:
        if pred():
            return True
        if check is not None:
            check()
        left = end - time.monotonic()
        if left <= 0:
            return False
        sleep(min(step, left))
