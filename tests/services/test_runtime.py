"""Signals stop services safely: the handler never takes the stop Event's lock itself."""

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from services.runtime import stop_on_signals, wait_until

ROOT = Path(__file__).resolve().parents[2]

# The old handler (stop.set() in the handler) could deadlock here: the main thread is inside
# stop.wait() holding the Event's lock when the signal's handler runs on that same thread. A
# deadlock never returns, so the loop runs in a child process that the test can time out.
SIGNALLED_WAITS = """
import os, signal, sys, threading
from services.runtime import stop_on_signals
for i in range(40):
    stop = stop_on_signals(signals=(signal.SIGTERM,))
    threading.Timer(0.001 * (i % 7), os.kill, (os.getpid(), signal.SIGTERM)).start()
    waited = 0
    while not stop.wait(0.0005):
        waited += 1
        if waited >= 10_000:
            sys.exit(f"signal {i} never set stop")
print("40 signals, 40 stops")
"""


def _restoring(fn):
    def wrapper():
        old = signal.getsignal(signal.SIGTERM)
        try:
            fn()
        finally:
            signal.signal(signal.SIGTERM, old)
    return wrapper


def test_signals_reach_a_main_thread_that_waits_on_stop():
    try:
        done = subprocess.run([sys.executable, "-c", SIGNALLED_WAITS], cwd=ROOT, capture_output=True, text=True,
                              timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail("a signal deadlocked a main thread waiting on stop (no exit within 60 s)")
    assert done.returncode == 0 and "40 stops" in done.stdout, done.stderr[-2000:]


@_restoring
def test_a_second_signal_runs_on_again():
    again = threading.Event()
    stop = stop_on_signals(on_again=again.set, signals=(signal.SIGTERM,))
    os.kill(os.getpid(), signal.SIGTERM)
    assert stop.wait(5) and not again.is_set()
    os.kill(os.getpid(), signal.SIGTERM)
    assert again.wait(5)


def test_wait_until_returns_on_truth_on_time_or_through_check():
    calls = []
    assert wait_until(lambda: calls.append(1) or len(calls) >= 3, 5, step=0.001) and len(calls) == 3
    assert not wait_until(lambda: False, 0.05, step=0.01)

    def dead():
        raise RuntimeError("child exited")

    with pytest.raises(RuntimeError, match="child exited"):
        wait_until(lambda: False, 5, check=dead)
    woke = threading.Condition()
    flag = []
    threading.Timer(0.05, lambda: (flag.append(1), woke.acquire(), woke.notify_all(), woke.release())).start()
    with woke:
        assert wait_until(lambda: flag, 5, sleep=woke.wait, step=10)  # a notify wakes it long before the step
