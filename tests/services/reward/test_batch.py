"""The batcher without the bus or a network: order, window, batch size, a result for every item;
and the engine's batched answers equal the unbatched ones."""

import threading
import time

import numpy as np
import pytest
import torch

from schemas import RewardPairQuery
from services.reward.batch import Batcher
from services.reward.engine import RewardEngine, run_jobs
from services.reward.model import TaskFunction, TaskFunctionRunner
from services.reward.preprocess import PreprocessSettings


class Recorder:
    """A `run` that squares its items and remembers each batch; `gate` holds a batch back."""

    def __init__(self):
        self.batches: list[list[int]] = []
        self.gate = threading.Event()
        self.gate.set()
        self.entered = threading.Event()

    def __call__(self, items):
        self.entered.set()
        self.gate.wait(5)
        self.batches.append(list(items))
        return [x * x for x in items]


def test_every_item_gets_its_own_result_in_arrival_order():
    rec = Recorder()
    b = Batcher(rec, window_s=0.02, max_batch=8)
    try:
        futs = [b.submit(i) for i in range(50)]
        assert [f.result(5) for f in futs] == [i * i for i in range(50)]
    finally:
        b.close()
    assert [x for batch in rec.batches for x in batch] == list(range(50))  # arrival order kept across batches
    assert max(len(batch) for batch in rec.batches) <= 8


def test_items_within_the_window_share_a_batch_and_the_first_waits_the_window():
    rec = Recorder()
    b = Batcher(rec, window_s=0.3, max_batch=64)
    try:
        t0 = time.monotonic()
        first = b.submit(1)
        time.sleep(0.05)
        second = b.submit(2)
        assert first.result(5) == 1 and second.result(5) == 4
        waited = time.monotonic() - t0
        late = b.submit(3)  # after the batch ran: the next one
        assert late.result(5) == 9
    finally:
        b.close()
    assert rec.batches == [[1, 2], [3]]
    assert 0.29 <= waited < 3.0  # held for the window from the first item's arrival, then run


def test_a_full_batch_runs_before_its_window_ends():
    rec = Recorder()
    b = Batcher(rec, window_s=10.0, max_batch=4)
    try:
        t0 = time.monotonic()
        futs = [b.submit(i) for i in range(4)]
        assert [f.result(5) for f in futs] == [0, 1, 4, 9]
        assert time.monotonic() - t0 < 5.0
    finally:
        b.close()
    assert rec.batches == [[0, 1, 2, 3]]


def test_urgent_items_go_first_and_wait_behind_one_batch_at_most():
    rec = Recorder()
    b = Batcher(rec, window_s=0.01, max_batch=4)
    try:
        rec.gate.clear()
        running = b.submit(100)  # the batch in progress
        assert rec.entered.wait(5)
        backlog = [b.submit(i) for i in range(10)]
        query = b.submit(-1, urgent=True)
        rec.gate.set()
        assert query.result(5) == 1 and running.result(5) == 100 * 100
        assert [f.result(5) for f in backlog] == [i * i for i in range(10)]
    finally:
        b.close()
    assert rec.batches[0] == [100]
    assert rec.batches[1] == [-1, 0, 1, 2]  # the query first, then the oldest frames: it waited one batch only
    assert [x for batch in rec.batches[2:] for x in batch] == list(range(3, 10))


def test_no_window_runs_each_item_alone_on_the_callers_thread():
    seen = []

    def run(items):
        seen.append((threading.get_ident(), list(items)))
        return [x + 1 for x in items]

    b = Batcher(run, window_s=0)
    assert not b.batching
    futs = [b.submit(i) for i in range(3)]
    assert all(f.done() for f in futs) and [f.result() for f in futs] == [1, 2, 3]
    assert seen == [(threading.get_ident(), [i]) for i in range(3)]


def test_a_failing_batch_fails_its_items_and_the_next_batch_still_runs():
    def run(items):
        if 13 in items:
            raise RuntimeError("bad frame")
        return items

    b = Batcher(run, window_s=0.05)
    try:
        futs = [b.submit(12), b.submit(13)]
        for f in futs:
            with pytest.raises(RuntimeError, match="bad frame"):
                f.result(5)
        assert b.submit(14).result(5) == 14
    finally:
        b.close()
    with pytest.raises(RuntimeError, match="closed"):
        b.submit(1)
    with pytest.raises(ValueError, match="batch window"):
        Batcher(run, window_s=-1)


def _runner(seed: int, input: str, goal: bool = False) -> TaskFunctionRunner:
    torch.manual_seed(seed)
    meta = {"task": "stack_blocks", "input": PreprocessSettings(size=32).model_dump(mode="json")}
    if goal:
        meta["goal_level"] = [0.3, -0.1, 0.2]
    return TaskFunctionRunner(TaskFunction(3, 3, 32, input=input), meta, device="cpu")


@pytest.mark.parametrize("input", ["state", "change"])
def test_batched_engines_of_two_rigs_answer_as_one_frame_at_a_time(input):
    """Two rigs' engines share one batcher; every streamed vector and pair reply equals the
    unbatched engine's, and equals the model's own pair call."""
    runners = {"main": _runner(1, input, goal=input == "state"), "left": _runner(2, input)}
    rng = np.random.default_rng(0)
    frames = {(rig, cam): [rng.integers(0, 256, (40, 50, 3), dtype=np.uint8) for _ in range(6)]
              for rig in ("r1", "r2") for cam in runners}
    batcher = Batcher(run_jobs, window_s=0.02, max_batch=16)
    batched = {rig: RewardEngine(runners, batcher=batcher) for rig in ("r1", "r2")}
    plain = {rig: RewardEngine(runners) for rig in ("r1", "r2")}
    streamed: dict[tuple[str, str, int], list[np.ndarray]] = {}
    try:
        for seq in range(1, 7):
            for (rig, cam), imgs in frames.items():
                for kind, engine in (("batched", batched[rig]), ("plain", plain[rig])):
                    engine.add_frame(cam, seq, imgs[seq - 1])
                    if cam == "main" and seq > 2:
                        engine.stream(cam, seq, 2, lambda r, k=(kind, rig, seq): streamed.setdefault(k, []).append(r))
        q = RewardPairQuery(cameras=["main", "left"], seq_a=[1, 2], seq_b=[5, 6])
        for rig in ("r1", "r2"):
            got, want = batched[rig].answer(q), plain[rig].answer(q)
            assert got.ok and want.ok, (got.error, want.error)
            np.testing.assert_allclose(got.r, want.r, atol=1e-5)
            assert len(got.to_goal) == len(want.to_goal) == 0  # "left" has no goal level: no half gap
            own = np.concatenate([runners["main"].reward(frames[rig, "main"][0], frames[rig, "main"][4]),
                                  runners["left"].reward(frames[rig, "left"][1], frames[rig, "left"][5])])
            np.testing.assert_allclose(got.r, own, atol=1e-5)
        deadline = time.monotonic() + 5
        while len(streamed) < 16 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        batcher.close()
    for rig in ("r1", "r2"):
        for seq in range(3, 7):
            [b], [p] = streamed["batched", rig, seq], streamed["plain", rig, seq]
            np.testing.assert_allclose(b, p, atol=1e-5)
    assert not np.allclose(streamed["batched", "r1", 3], streamed["batched", "r2", 3])  # each rig its own frames


def test_a_hurried_item_leaves_the_queue_for_the_next_batch():
    rec = Recorder()
    b = Batcher(rec, window_s=0.01, max_batch=4)
    try:
        rec.gate.clear()
        running = b.submit(100)
        assert rec.entered.wait(5)
        backlog = [b.submit(i) for i in range(10)]
        b.hurry(backlog[8])  # a query needs frame 8 now
        b.hurry(running)  # already taken: nothing to do
        rec.gate.set()
        assert [f.result(5) for f in backlog] == [i * i for i in range(10)] and running.result(5) == 10_000
    finally:
        b.close()
    assert rec.batches[1] == [8, 0, 1, 2]
    assert [x for batch in rec.batches[2:] for x in batch] == [3, 4, 5, 6, 7, 9]


def test_a_query_hurries_its_frames_and_the_stream_still_gets_every_vector():
    runner = _runner(1, "state", goal=True)
    rng = np.random.default_rng(1)
    imgs = [rng.integers(0, 256, (40, 50, 3), dtype=np.uint8) for _ in range(4)]
    gate, entered, order = threading.Event(), threading.Event(), []

    def gated(jobs):  # holds the first batch back while the queue fills; records which frame ran when
        entered.set()
        gate.wait(5)
        order.extend(next(s for s, img in enumerate(imgs, start=1) if np.array_equal(runner.prep(img), job[1]))
                     for job in jobs)
        return run_jobs(jobs)

    batcher = Batcher(gated, window_s=0.01, max_batch=1)
    engine, plain = RewardEngine({"main": runner}, batcher=batcher), RewardEngine({"main": runner})
    got: dict[int, np.ndarray] = {}
    replies = []
    try:
        for seq, img in enumerate(imgs, start=1):
            engine.add_frame("main", seq, img)
            plain.add_frame("main", seq, img)
        assert entered.wait(5)  # frame 1's batch is in progress (on a loaded machine the worker may start late)
        engine.stream("main", 4, 2, lambda r: got.setdefault(4, r))  # needs frames 2 and 4
        query = threading.Thread(target=lambda: replies.append(
            engine.answer(RewardPairQuery(cameras=["main"], seq_a=[4], seq_b=[4]))))
        query.start()
        time.sleep(0.2)  # the query has hurried frame 4 and waits
        gate.set()
        query.join(5)
        deadline = time.monotonic() + 5
        while 4 not in got and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        batcher.close()
    assert replies and replies[0].ok, replies
    assert order == [1, 4, 2, 3]  # frame 4 went right after the batch in progress
    want = {}
    plain.stream("main", 4, 2, lambda r: want.setdefault(4, r))
    np.testing.assert_allclose(got[4], want[4], atol=1e-5)  # frame 4 was scored before frame 2: still streamed
