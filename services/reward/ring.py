"""A bounded buffer of recent frames per camera, held as prepared (services/reward/engine.py HeldFrame), looked up by frame seq."""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Any


class FrameLookupError(LookupError):
    """A frame seq asked for is not (or no longer) in the buffer: `camera` and `seq` name it (None
    when the camera is not served at all)."""

    def __init__(self, message: str, camera: str | None = None, seq: int | None = None):
        super().__init__(message)
        self.camera, self.seq = camera, seq


# A query may name a frame this far ahead of the newest one held: it may still be in flight (the
# controller saw it first) and is worth a short wait. Anything further ahead is answered at once.
IN_FLIGHT = 32


class FrameRing:
    """Thread-safe: frames arrive on Zenoh threads, queries on others."""

    def __init__(self, camera: str, capacity: int = 64):
        if not 2 <= capacity <= 10_000:
            raise ValueError(f"ring capacity {capacity} is out of range: use 2..10000 frames")
        self.camera = camera
        self.capacity = capacity
        self._frames: OrderedDict[int, Any] = OrderedDict()
        self._cond = threading.Condition()

    def add(self, seq: int, held: Any) -> None:
        with self._cond:
            if self._frames and seq <= next(reversed(self._frames)):
                # A restarted camera counts from 1 again: older seqs describe another stream.
                self._frames.clear()
            self._frames[seq] = held
            while len(self._frames) > self.capacity:
                self._frames.popitem(last=False)
            self._cond.notify_all()

    def newest(self) -> int | None:
        with self._cond:
            return next(reversed(self._frames)) if self._frames else None

    def lacks(self, seqs: list[int]) -> tuple[list[int], tuple[int, int] | None]:
        """Which of `seqs` the buffer does not hold, and what it holds: (lo, hi), or None (no frame
        yet); one look, so the two agree."""
        with self._cond:
            return [s for s in seqs if s not in self._frames], self._span()

    def _span(self) -> tuple[int, int] | None:
        return (next(iter(self._frames)), next(reversed(self._frames))) if self._frames else None

    def in_flight(self, seq: int) -> bool:
        """Not held yet, but close enough ahead of the newest frame to be on its way."""
        with self._cond:
            if not self._frames:
                return False
            newest = next(reversed(self._frames))
            return newest < seq <= newest + IN_FLIGHT

    def get(self, seq: int, wait_s: float = 0.0) -> Any:
        """The frame `seq`; waits up to `wait_s` for one still in flight (see IN_FLIGHT), never for others."""
        with self._cond:
            if wait_s > 0 and self.in_flight(seq):
                self._cond.wait_for(lambda: seq in self._frames or next(reversed(self._frames)) > seq, wait_s)
            if seq in self._frames:
                return self._frames[seq]
            span = self._span()
            if span is None:
                raise FrameLookupError(f"camera {self.camera}: frame {seq} unknown, no frames received yet",
                                       self.camera, seq)
            lo, hi = span
            why = "expired" if seq < lo else "unknown"
            raise FrameLookupError(f"camera {self.camera}: frame {seq} {why}, buffer holds {lo}..{hi}", self.camera, seq)
