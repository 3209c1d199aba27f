"""The reward service's logic without the bus: frames in, R(a -> b) out."""

from __future__ import annotations

import time

import numpy as np

from schemas import RewardPairQuery, RewardPairReply
from services.reward.model import TaskFunctionRunner
from services.reward.ring import FrameLookupError, FrameRing


class RewardEngine:
    """One task-function runner and one frame ring per camera; vectors of cameras are stacked."""

    def __init__(self, runners: dict[str, TaskFunctionRunner], capacity: int = 64, wait_s: float = 0.5):
        if not runners:
            raise ValueError("the reward engine needs at least one camera with a model")
        self.runners = runners
        self.rings = {cam: FrameRing(cam, capacity) for cam in runners}
        self.wait_s = wait_s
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
            if cam not in self.runners:
                raise FrameLookupError(f"camera {cam!r} is not served here (serving: {', '.join(self.runners)})")
            ring = self.rings[cam]
            pa, pb = ring.get(a, self.wait_s), ring.get(b, self.wait_s)
            parts.append(self.runners[cam].reward_prepped(pa, pb))
        return np.concatenate(parts)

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
