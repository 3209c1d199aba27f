"""Signals stop services safely: the handler never takes the stop Event's lock itself."""

import os
import signal
import threading

from services.runtime import stop_on_signals


def _restoring(fn):
    def wrapper():
        old = signal.getsignal(signal.SIGTERM)
        try:
            fn()
        finally:
            signal.signal(signal.SIGTERM, old)
    return wrapper


@_restoring
def test_signals_reach_a_main_thread_that_waits_on_stop():
    # The old handler (stop.set() in the handler) could deadlock here: the main thread is inside
    # stop.wait() holding the Event's lock when the signal's handler runs on that same thread.
    for i in range(40):
        stop = stop_on_signals(signals=(signal.SIGTERM,))
        threading.Timer(0.001 * (i % 7), os.kill, (os.getpid(), signal.SIGTERM)).start()
        waited = 0
        while not stop.wait(0.0005):
            waited += 1
            assert waited < 10_000, f"signal {i} never set stop"


@_restoring
def test_a_second_signal_runs_on_again():
    again = threading.Event()
    stop = stop_on_signals(on_again=again.set, signals=(signal.SIGTERM,))
    os.kill(os.getpid(), signal.SIGTERM)
    assert stop.wait(5) and not again.is_set()
    os.kill(os.getpid(), signal.SIGTERM)
    assert again.wait(5)
