"""The reward service's logic without the bus: frames in, R(a -> b) out."""

from __future__ import annotations

import threading
import time

import numpy as np

from schemas import RewardPairQuery, RewardPairReply
from services.reward.model import TaskFunctionRunner
from services.reward.ring import FrameLookupError, FrameRing


class RewardEngine:
    """One task-function runner and one frame ring per camera; vectors of cameras are stacked."""

    def __init__(self, runners: dict[str, TaskFunctionRunner], capacity: int = 64, wait_s: float = 0.5,
                 max_waiting: int = 1):
        """`max_waiting`: queries that may wait for an in-flight frame at once; give it fewer than the
        threads answering queries, so queries for frames held are always served without waiting."""
        if not runners:
            raise ValueError("the reward engine needs at least one camera with a model")
        self.runners = runners
        self.rings = {cam: FrameRing(cam, capacity) for cam in runners}
        self.wait_s = wait_s
        self._waiting = threading.BoundedSemaphore(max(max_waiting, 1))
        self.model_name = ",".join(f"{cam}:{r.metadata.get('task', '?')}" for cam, r in runners.items())

    @property
    def cameras(self) -> list[str]:
        return list(self.runners)

    def add_frame(self, camera: str, seq: int, image: np.ndarray) -> None:
        if camera not in self.runners:
            return
        if image.shape[2] != 3:
            raise ValueError(f"camera {camera}: frame has {image.shape[2]} channels, the task function needs RGB")
        self.rings[camera].add(seq, self.runners[camera].prep(image))

    def reward(self, cameras: list[str], seq_a: list[int], seq_b: list[int]) -> np.ndarray:
        parts = []
        for cam, a, b in zip(cameras, seq_a, seq_b, strict=True):
            ring = self._ring(cam)
            pa, pb = self._frame(ring, a), self._frame(ring, b)
            parts.append(self.runners[cam].reward_prepped(pa, pb))
        return np.concatenate(parts)

    def _ring(self, cam: str) -> FrameRing:
        if cam not in self.rings:
            raise FrameLookupError(f"camera {cam!r} is not served here (serving: {', '.join(self.runners)})")
        return self.rings[cam]

    def triage(self, query: RewardPairQuery) -> RewardPairReply | None:
        """The answer at once (no inference, no wait) to a query for a camera not served or a frame
        neither held nor on its way; None for one worth computing."""
        try:
            for cam, a, b in zip(query.cameras, query.seq_a, query.seq_b, strict=True):
                ring = self._ring(cam)
                for seq in (a, b):
                    if not ring.in_flight(seq):
                        ring.get(seq)  # raises if unknown or expired
        except FrameLookupError as exc:
            return RewardPairReply(ok=False, error=str(exc), model=self.model_name)
        return None

    def _frame(self, ring: FrameRing, seq: int) -> np.ndarray:
        try:
            return ring.get(seq)
        except FrameLookupError:
            # Waiting is for frames on their way, and only a few queries at a time wait: a flood
            # of queries for frames that never come is answered at once.
            if not ring.in_flight(seq) or not self._waiting.acquire(blocking=False):
                raise
        try:
            return ring.get(seq, self.wait_s)
        finally:
            self._waiting.release()

    def answer(self, query: RewardPairQuery) -> RewardPairReply:
        """Never raises for a bad request: the reply says what was wrong."""
        t0 = time.perf_counter()
        try:
            r = self.reward(query.cameras, query.seq_a, query.seq_b)
        except FrameLookupError as exc:
            return RewardPairReply(ok=False, error=str(exc), model=self.model_name)
        if not np.all(np.isfinite(r)):
            return RewardPairReply(ok=False, error="task function returned a non-finite reward", model=self.model_name)
        return RewardPairReply(ok=True, r=[float(x) for x in r], model=self.model_name,
                               infer_ms=(time.perf_counter() - t0) * 1e3)
