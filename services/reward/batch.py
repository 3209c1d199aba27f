"""Work from many threads run together in batches: one forward pass for the frames of every rig.

Pure logic, no torch and no bus: the reward service gives it a function that runs a list of jobs
through the network at once (services/reward/engine.py run_jobs).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from typing import Generic, TypeVar

log = logging.getLogger("eyehand.reward")

T = TypeVar("T")
R = TypeVar("R")


class Batcher(Generic[T, R]):
    """`submit(item)` from any thread returns a Future of its result; one worker thread calls
    `run(items) -> results` (one result per item, in the items' order) on the items that arrived
    within `window_s` of the oldest one waiting, at most `max_batch` at a time: urgent items first,
    then the others in arrival order. A worker that comes back from a long batch finds its oldest
    item already past the window and runs at once, so batches grow with the load and an item waits
    at most the window plus the batch in progress. An urgent item (a pair query, or an item a
    query `hurry`s) never waits behind more than one batch of others, however many are queued.

    `window_s` 0: no batching and no thread: `submit` runs the item alone on the caller's thread."""

    def __init__(self, run: Callable[[Sequence[T]], Sequence[R]], window_s: float, max_batch: int = 64,
                 name: str = "batcher"):
        if window_s < 0:
            raise ValueError(f"batch window {window_s} s is invalid: use 0 (no batching) or more")
        if max_batch < 1:
            raise ValueError(f"max batch {max_batch} is invalid: use 1 or more")
        self.run, self.window_s, self.max_batch = run, window_s, max_batch
        self._urgent: deque[tuple[float, T, Future]] = deque()
        self._queue: deque[tuple[float, T, Future]] = deque()
        self._cond = threading.Condition()
        self._closed = False
        self._thread = None
        if window_s > 0:
            self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
            self._thread.start()

    @property
    def batching(self) -> bool:
        return self._thread is not None

    def submit(self, item: T, urgent: bool = False) -> Future:
        fut: Future = Future()
        if not self.batching:
            self._run([(item, fut)])
            return fut
        with self._cond:
            if self._closed:
                raise RuntimeError("batcher is closed")
            (self._urgent if urgent else self._queue).append((time.monotonic(), item, fut))
            self._cond.notify()
        return fut

    def hurry(self, fut: Future) -> None:
        """Make the queued item of `fut` urgent (a query needs it now); no-op once it has been taken."""
        with self._cond:
            for i, entry in enumerate(self._queue):
                if entry[2] is fut:
                    del self._queue[i]
                    self._urgent.append(entry)
                    self._cond.notify()
                    return

    def take(self) -> list[tuple[T, Future]] | None:
        """The next batch, once it is due; None when closed and drained."""
        with self._cond:
            while True:
                waiting = len(self._urgent) + len(self._queue)
                if not waiting:
                    if self._closed:
                        return None
                    self._cond.wait()
                    continue
                oldest = min(q[0][0] for q in (self._urgent, self._queue) if q)
                left = oldest + self.window_s - time.monotonic()
                if waiting >= self.max_batch or left <= 0 or self._closed:
                    break
                self._cond.wait(left)
            out = []
            for q in (self._urgent, self._queue):
                while q and len(out) < self.max_batch:
                    _, item, fut = q.popleft()
                    out.append((item, fut))
            return out

    def _run(self, batch: list[tuple[T, Future]]) -> None:
        batch = [(item, fut) for item, fut in batch if fut.set_running_or_notify_cancel()]
        if not batch:
            return
        try:
            results = self.run([item for item, _ in batch])
            if len(results) != len(batch):
                raise RuntimeError(f"batch of {len(batch)} gave {len(results)} results")
        except Exception as exc:  # every waiter hears of it; the worker goes on
            log.exception("batch of %d failed: %s", len(batch), exc)
            for _, fut in batch:
                fut.set_exception(exc)
            return
        for (_, fut), res in zip(batch, results, strict=True):
            fut.set_result(res)

    def _loop(self) -> None:
        while (batch := self.take()) is not None:
            self._run(batch)

    def close(self, timeout: float = 5.0) -> None:
        """Run what is queued, then stop the worker."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
