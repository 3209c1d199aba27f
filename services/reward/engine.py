"""The reward service's logic without the bus: frames in, R(a -> b) out."""

from __future__ import annotations

import time

import numpy as np

from schemas import RewardPairQuery, RewardPairReply
from services.bus import SLOW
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

    def add_frame(self, camera: str, seq: int, image: np.ndarray, carrier_hidden: bool = False) -> None:
        if camera not in self.runners:
            return
        if image.shape[2] != 3:
            raise ValueError(f"camera {camera}: frame has {image.shape[2]} channels, the task function needs RGB")
        wants = self.runners[camera].settings.carrier_hidden
        if carrier_hidden != wants:
            raise ValueError(f"camera {camera}: the model was trained on frames whose carrier is "
                             f"{'hidden' if wants else 'visible'}, this frame's is "
                             f"{'hidden' if carrier_hidden else 'visible'}: start the camera "
                             f"{'with' if wants else 'without'} --hide-carrier")
        self.rings[camera].add(seq, self.runners[camera].prep(image))

    def reward(self, cameras: list[str], seq_a: list[int], seq_b: list[int]) -> np.ndarray:
        return self.reward_and_goal(cameras, seq_a, seq_b)[0]

    def reward_and_goal(self, cameras: list[str], seq_a: list[int],
                        seq_b: list[int]) -> tuple[np.ndarray, np.ndarray | None]:
        """R(a -> b) and R(b -> goal), stacked over cameras; the second is None unless every camera's
        model has a goal level."""
        parts, gaps = [], []
        for cam, a, b in zip(cameras, seq_a, seq_b, strict=True):
            ring = self._ring(cam)
            pa, pb = self._frame(ring, a), self._frame(ring, b)
            r, gap = self.runners[cam].reward_and_goal_prepped(pa, pb)
            parts.append(r)
            gaps.append(gap)
        return np.concatenate(parts), (None if any(g is None for g in gaps) else np.concatenate(gaps))

    def _ring(self, cam: str) -> FrameRing:
        if cam not in self.rings:
            raise FrameLookupError(f"camera {cam!r} is not served here (serving: {', '.join(self.runners)})")
        return self.rings[cam]

    def triage(self, query: RewardPairQuery) -> RewardPairReply | str | None:
        """Before a query is queued: the answer at once (no inference, no wait) for a camera not served
        or a frame neither held nor on its way; "slow" for one that waits for a frame on its way (it
        queues apart, so a flood of those never delays queries for frames held); None for the rest."""
        waits = False
        try:
            for cam, a, b in zip(query.cameras, query.seq_a, query.seq_b, strict=True):
                ring = self._ring(cam)
                for seq in (a, b):
                    if ring.in_flight(seq):
                        waits = True
                    else:
                        ring.get(seq)  # raises if unknown or expired
        except FrameLookupError as exc:
            return RewardPairReply(ok=False, error=str(exc), model=self.model_name)
        return SLOW if waits else None

    def _frame(self, ring: FrameRing, seq: int) -> np.ndarray:
        return ring.get(seq, self.wait_s)  # waits only for a frame on its way (see FrameRing.in_flight)

    def answer(self, query: RewardPairQuery) -> RewardPairReply:
        """Never raises for a bad request: the reply says what was wrong."""
        t0 = time.perf_counter()
        try:
            r, gap = self.reward_and_goal(query.cameras, query.seq_a, query.seq_b)
        except FrameLookupError as exc:
            return RewardPairReply(ok=False, error=str(exc), model=self.model_name)
        if not np.all(np.isfinite(r)) or (gap is not None and not np.all(np.isfinite(gap))):
            return RewardPairReply(ok=False, error="task function returned a non-finite reward", model=self.model_name)
        return RewardPairReply(ok=True, r=[float(x) for x in r], to_goal=[] if gap is None else [float(x) for x in gap],
                               model=self.model_name, infer_ms=(time.perf_counter() - t0) * 1e3)
