"""The reward service's logic without the bus: frames in, R(a -> b) out.

Each frame is decoded and prepared (cropped, resized) once on arrival and held prepared in its
camera's ring. A state-input model's potential p(frame) is computed once per frame too, in a
batch with the other frames that arrived (services/reward/batch.py), so R(a -> b) = tanh(p(b) -
p(a)) costs no network pass at query time. A change-input model scores the pair (b - a) itself:
the streamed vectors and the pair queries go through the batcher as pairs, queries first.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass

import numpy as np

from schemas import HeldFrames, RewardPairQuery, RewardPairReply
from services.bus import SLOW
from services.reward.batch import Batcher
from services.reward.model import Runner
from services.reward.ring import FrameLookupError, FrameRing

# A job for the network: (runner, a, None) is the potential of prepared frame a (state input);
# (runner, a, b) the reward of the pair a -> b (change input).
Job = tuple[Runner, np.ndarray, "np.ndarray | None"]
# How long a query waits for a result from the batcher before it gives up (the batcher is stuck).
RESULT_TIMEOUT_S = 10.0


def run_jobs(jobs: Sequence[Job]) -> list[np.ndarray]:
    """One forward pass per model and job kind over all the jobs given; results in the jobs' order."""
    groups: dict[tuple[int, bool], list[int]] = {}
    for i, (runner, _, b) in enumerate(jobs):
        groups.setdefault((id(runner), b is None), []).append(i)
    out: list[np.ndarray] = [None] * len(jobs)  # type: ignore[list-item]
    for (_, potential), idx in groups.items():
        runner = jobs[idx[0]][0]
        a = np.stack([jobs[i][1] for i in idx])
        res = runner.potentials_prepped(a) if potential else runner.rewards_prepped(a, np.stack([jobs[i][2] for i in idx]))
        for i, r in zip(idx, res, strict=True):
            out[i] = r
    return out


@dataclass
class HeldFrame:
    """A frame as the ring holds it: prepared once, and (state input) its potential once."""

    prepped: np.ndarray
    potential: Future | None = None


class RewardEngine:
    """One task-function runner and one frame ring per camera; vectors of cameras are stacked.
    `batcher` runs the network's jobs (share one between the engines of a fleet so that all rigs'
    frames go through in one pass); without one every job runs alone on the caller's thread."""

    def __init__(self, runners: dict[str, Runner], capacity: int = 64, wait_s: float = 0.5,
                 batcher: Batcher | None = None):
        if not runners:
            raise ValueError("the reward engine needs at least one camera with a model")
        self.runners = runners
        self.rings = {cam: FrameRing(cam, capacity) for cam in runners}
        self.wait_s = wait_s
        self.batcher = batcher or Batcher(run_jobs, 0.0)
        self.model_name = ",".join(f"{cam}:{r.metadata.get('task', '?')}" for cam, r in runners.items())

    @property
    def cameras(self) -> list[str]:
        return list(self.runners)

    def add_frame(self, camera: str, seq: int, image: np.ndarray, carrier_hidden: bool = False,
                  scene_hidden: bool = False) -> HeldFrame | None:
        if camera not in self.runners:
            return None
        if image.shape[2] != 3:
            raise ValueError(f"camera {camera}: frame has {image.shape[2]} channels, the task function needs RGB")
        runner = self.runners[camera]
        for what, flag, wants, got in (("scene", "--hide-scene", runner.settings.scene_hidden, scene_hidden),
                                       ("carrier", "--hide-carrier", runner.settings.carrier_hidden, carrier_hidden)):
            if got != wants:
                raise ValueError(f"camera {camera}: the model was trained on frames whose {what} is "
                                 f"{'hidden' if wants else 'visible'}, this frame's is "
                                 f"{'hidden' if got else 'visible'}: start the camera "
                                 f"{'with' if wants else 'without'} {flag}")
        held = HeldFrame(runner.prep(image))
        if runner.model.input == "state":
            held.potential = self.batcher.submit((runner, held.prepped, None))
        self.rings[camera].add(seq, held)
        return held

    def stream(self, camera: str, seq: int, gap: int, emit: Callable[[np.ndarray], None]) -> None:
        """`emit(R(seq - gap -> seq))` once it is computed (on the batcher's thread), if both frames are held."""
        ring, runner = self._ring(camera), self.runners[camera]
        try:
            a, b = ring.get(seq - gap), ring.get(seq)
        except FrameLookupError:
            return
        if b.potential is None:  # change input: the pair goes through the network

            def scored(f: Future) -> None:
                if f.exception() is None:
                    emit(f.result())

            self.batcher.submit((runner, a.prepped, b.prepped)).add_done_callback(scored)
            return

        def both(_f: Future) -> None:
            if a.potential.exception() is None and b.potential.exception() is None:
                emit(runner.reward_from_potentials(a.potential.result(), b.potential.result()))

        def after_b(f: Future) -> None:  # a's potential usually came first (arrival order), unless a query hurried b's
            if a.potential.done():
                both(f)
            else:
                a.potential.add_done_callback(both)

        b.potential.add_done_callback(after_b)

    def reward(self, cameras: list[str], seq_a: list[int], seq_b: list[int]) -> np.ndarray:
        return self.reward_and_goal(cameras, seq_a, seq_b)[0]

    def reward_and_goal(self, cameras: list[str], seq_a: list[int],
                        seq_b: list[int]) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """R(a -> b), R(b -> goal) and the goal level - potential(b) unsquashed, stacked over cameras; the
        last two are None unless every camera's model has a goal level (and, the last, state input).
        All cameras' pairs are handed to the batcher before any is waited for."""
        pending = []
        for cam, a, b in zip(cameras, seq_a, seq_b, strict=True):
            ring = self._ring(cam)
            fa, fb = self._frame(ring, a), self._frame(ring, b)
            if fb.potential is None:
                pending.append((None, self.batcher.submit((self.runners[cam], fa.prepped, fb.prepped), urgent=True), None))
            else:  # frames still queued for their potential skip the line: a query waits one batch at most
                self.batcher.hurry(fa.potential)
                self.batcher.hurry(fb.potential)
                pending.append((self.runners[cam], fa.potential, fb.potential))
        parts, gaps, levels = [], [], []
        for runner, fa, fb in pending:
            if runner is None:
                parts.append(fa.result(RESULT_TIMEOUT_S))
                gaps.append(None)
                levels.append(None)
                continue
            pa, pb = fa.result(RESULT_TIMEOUT_S), fb.result(RESULT_TIMEOUT_S)
            parts.append(runner.reward_from_potentials(pa, pb))
            gaps.append(runner.gap_from_potential(pb))
            levels.append(runner.level_gap_from_potential(pb))

        def stacked(xs: list) -> np.ndarray | None:
            return None if any(x is None for x in xs) else np.concatenate(xs)
        return np.concatenate(parts), stacked(gaps), stacked(levels)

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
            return self.not_held(query, exc)
        return SLOW if waits else None

    def not_held(self, query: RewardPairQuery, exc: FrameLookupError) -> RewardPairReply:
        """The refusal for a query whose frames are not all held: the error, and per camera of the
        query the frames not held and what its ring holds (RewardPairReply.missing, .held)."""
        missing: dict[str, list[int]] = {}
        held = {}
        if exc.camera is not None:  # a camera served here (not one this service does not know)
            asked: dict[str, list[int]] = {}
            for cam, a, b in zip(query.cameras, query.seq_a, query.seq_b, strict=True):
                if cam in self.rings:
                    seqs = asked.setdefault(cam, [])
                    seqs += [s for s in (a, b) if s not in seqs]
            for cam, seqs in asked.items():
                lacks, span = self.rings[cam].lacks(seqs)
                if cam == exc.camera and exc.seq not in lacks:  # it came since: named all the same
                    lacks.append(exc.seq)
                if lacks:
                    missing[cam] = lacks
                    if span is not None:
                        held[cam] = HeldFrames(lo=span[0], hi=span[1])
        return RewardPairReply(ok=False, error=str(exc), model=self.model_name, missing=missing, held=held)

    def _frame(self, ring: FrameRing, seq: int) -> HeldFrame:
        return ring.get(seq, self.wait_s)  # waits only for a frame on its way (see FrameRing.in_flight)

    def answer(self, query: RewardPairQuery) -> RewardPairReply:
        """Never raises for a bad request: the reply says what was wrong."""
        t0 = time.perf_counter()
        try:
            r, gap, level = self.reward_and_goal(query.cameras, query.seq_a, query.seq_b)
        except FrameLookupError as exc:
            return self.not_held(query, exc)
        except FutureTimeout:
            return RewardPairReply(ok=False, error=f"inference took over {RESULT_TIMEOUT_S:g} s", model=self.model_name)
        if not all(x is None or np.all(np.isfinite(x)) for x in (r, gap, level)):
            return RewardPairReply(ok=False, error="task function returned a non-finite reward", model=self.model_name)
        # Measured here, for the frames answered, not on every frame's arrival (the streaming hot path).
        shares = {}
        for cam, seq in zip(query.cameras, query.seq_b, strict=True):
            runner = self.runners[cam]
            if not runner.sees_object:
                continue
            try:
                held = self.rings[cam].get(seq)
            except FrameLookupError:  # expired since it was scored: the reward stands, the share is unknown
                continue
            shares[cam] = min(float(runner.object_share_prepped(held.prepped[None])[0]), 1000.0)
        return RewardPairReply(ok=True, r=[float(x) for x in r], to_goal=[] if gap is None else [float(x) for x in gap],
                               level_gap=[] if level is None else [float(x) for x in level], model=self.model_name,
                               infer_ms=(time.perf_counter() - t0) * 1e3, object_share=shares)
