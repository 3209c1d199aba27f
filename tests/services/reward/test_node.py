"""The reward service as a process: pair queries, stacked cameras, clear errors, never a crash."""

import numpy as np
import pytest
from procs import wait_for

from schemas import HeldFrames, JointCommand, RewardPairQuery, RewardPairReply, RewardVector
from schemas import keys as K
from services.bus import Bus, BusSettings, RemoteError
from services.reward.model import TaskFunctionRunner


def frames(n, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (60, 80, 3), dtype=np.uint8) for _ in range(n)]


def test_pair_queries_match_the_model_and_errors_say_why(procs, model_file):
    procs.start("reward", "run", "reward", "--model", str(model_file), "--camera", "main", "--camera", "side",
                "--buffer", "8", "--device", "cpu")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        stream: list[RewardVector] = []
        bus.subscribe(K.reward_vector(bus.rig), RewardVector, lambda m, k: stream.append(m))
        assert wait_for(lambda: bus.alive_now(K.alive_of(bus.rig, "reward")), 30), procs.log("reward")
        pubs = {c: bus.publisher(K.camera_frame(bus.rig, c)) for c in ("main", "side")}
        imgs = {"main": frames(6, 1), "side": frames(6, 2)}

        def held(cam, seq):
            one = RewardPairQuery(cameras=[cam], seq_a=[seq], seq_b=[seq])
            return bus.query(K.reward_pair(bus.rig), one, RewardPairReply, timeout=5).ok

        # One frame at a time, each held before the next: puts drop on congestion (Zenoh's default, right for a
        # live camera), so a burst of 12 on a busy machine lost the last ones.
        for i in range(6):
            for c in ("main", "side"):
                seq = pubs[c].put_frame(c, imgs[c][i])
                assert wait_for(lambda c=c, seq=seq: held(c, seq), 10), f"{c} frame {seq} never held"
        q = RewardPairQuery(cameras=["main", "side"], seq_a=[1, 2], seq_b=[5, 6])
        reply = bus.query(K.reward_pair(bus.rig), q, RewardPairReply, timeout=5)
        assert reply.ok, reply.error
        local = TaskFunctionRunner.from_file(model_file, device="cpu")
        expected = np.concatenate([local.reward(imgs["main"][0], imgs["main"][4]), local.reward(imgs["side"][1], imgs["side"][5])])
        assert np.allclose(reply.r, expected, atol=1e-5)  # stacked: main's 3 then side's 3
        # unknown, expired, unserved camera: error replies that say so, and (frames not held) say in
        # fields which frames it lacks and what it holds: a future frame, far ahead (answered at once)
        # or next (on its way: waited for, --wait-s)
        for future in (999, 7):
            q = RewardPairQuery(cameras=["main", "side"], seq_a=[1, 2], seq_b=[future, 6])
            bad = bus.query(K.reward_pair(bus.rig), q, RewardPairReply, timeout=5)
            assert not bad.ok and f"frame {future} unknown" in bad.error
            assert bad.missing == {"main": [future]} and bad.held == {"main": HeldFrames(lo=1, hi=6)}, bad

        sent = []

        def one_more_then_expired():  # newer frames push frame 1 out of the 8-frame buffer
            sent.append(pubs["main"].put_frame("main", imgs["main"][0]))
            old = RewardPairQuery(cameras=["main"], seq_a=[1], seq_b=[2])
            expired.append(bus.query(K.reward_pair(bus.rig), old, RewardPairReply))
            return "expired" in expired[-1].error

        expired: list[RewardPairReply] = []
        assert wait_for(one_more_then_expired, 20)
        span = expired[-1].held["main"]
        assert 1 in expired[-1].missing["main"] and 1 < span.lo <= span.hi <= sent[-1] and span.hi - span.lo < 8
        nocam = bus.query(K.reward_pair(bus.rig), RewardPairQuery(cameras=["top"], seq_a=[1], seq_b=[2]), RewardPairReply)
        assert not nocam.ok and "not served" in nocam.error
        with pytest.raises(RemoteError, match="where RewardPairQuery was expected"):
            bus.query(K.reward_pair(bus.rig), JointCommand(session="test", robot="x", q=[1.0]), RewardPairReply)
        # still serving after all that
        newest = RewardPairQuery(cameras=["main"], seq_a=[sent[-3]], seq_b=[sent[-1]])
        ok = bus.query(K.reward_pair(bus.rig), newest, RewardPairReply)
        assert ok.ok and len(ok.r) == 3, ok.error
        assert wait_for(lambda: len(stream) > 0, 3) and len(stream[-1].r) == 3


def test_missing_model_is_a_clear_error(procs, tmp_path):
    proc = procs.start("reward", "run", "reward", "--model", str(tmp_path / "nope.safetensors"))
    assert proc.wait(60) == 2
    assert "does not exist" in procs.log("reward")


def test_a_flood_of_queries_for_frames_that_never_come_does_not_delay_real_ones(procs, model_file):
    import threading
    import time

    from schemas import encode

    procs.start("reward", "run", "reward", "--model", str(model_file), "--device", "cpu")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus, \
            Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as hostile:
        assert wait_for(lambda: bus.alive_now(K.alive_of(bus.rig, "reward")), 30), procs.log("reward")
        pub = bus.publisher(K.camera_frame(bus.rig, "main"))
        for img in frames(3):
            seq = pub.put_frame("main", img)
        real = RewardPairQuery(cameras=["main"], seq_a=[seq - 1], seq_b=[seq])
        assert wait_for(lambda: bus.query(K.reward_pair(bus.rig), real, RewardPairReply, timeout=5).ok, 10)
        # Queries for frames never sent, 200 at a time for as long as the real queries go on: half just
        # ahead of the newest frame (they might be in flight, so worth a wait), half far ahead.
        flood = [encode(RewardPairQuery(cameras=["main"], seq_a=[seq], seq_b=[seq + 1 + i % 2 * 10**6])) for i in range(200)]
        done = threading.Event()

        pending = []

        def flooding():  # each flooder sends 200 at once, collects the answers, and again
            while not done.is_set():
                batch = [hostile.session.get(K.reward_pair(bus.rig), payload=p, timeout=20) for p in flood]
                pending.extend([r for replies in batch for r in replies] or [None])

        flooders = [threading.Thread(target=flooding) for _ in range(4)]
        for f in flooders:
            f.start()
        took = []
        try:
            time.sleep(0.2)
            for _ in range(100):  # a real servo's queries meanwhile
                t = time.perf_counter()
                reply = bus.query(K.reward_pair(bus.rig), real, RewardPairReply, timeout=5)
                took.append(time.perf_counter() - t)
                assert reply.ok, reply.error
                time.sleep(0.02)
        finally:
            done.set()
            for f in flooders:
                f.join(60)
        assert None not in pending and len(pending) % 200 == 0  # every hostile query got its answer, none hung
        busy = sum(1 for r in pending if r.err is not None and b"busy" in r.err.payload.to_bytes())
        p50, p99 = np.percentile(took, [50, 99])
        print(f"real queries during a flood of {len(pending)} queries for missing frames ({busy} answered busy): "
              f"p50 {p50 * 1e3:.1f} ms, p99 {p99 * 1e3:.1f} ms, max {max(took) * 1e3:.1f} ms")
        # Not a speed target (the machine may be busy: p50 measured 5-140 ms): a query for a frame just
        # ahead waits up to 0.5 s for it, and when those were answered one at a time every real query
        # queued behind them for seconds and timed out. Under half that wait, none queued behind one.
        assert p99 < 1.0 and p50 < 0.25, took
        assert bus.query(K.reward_pair(bus.rig), real, RewardPairReply, timeout=5).ok  # still serving


@pytest.mark.parametrize("input", ["change", "state"])
def test_two_rigs_batched_get_the_rewards_of_one_frame_at_a_time(procs, model_file, tmp_path, input):
    """One process serves two rigs with batching on: both rigs' frames go through the network in
    batches, and every pair reply and streamed vector equals the model run on one pair at a time."""
    import threading

    import torch

    from services.reward.model import TaskFunction, save_model

    if input == "state":
        torch.manual_seed(1)
        model_file = save_model(tmp_path / "state.safetensors", TaskFunction(d=3, in_channels=3, size=32, input="state"),
                                {"task": "stack_blocks", "input": {"size": 32, "colour": "rgb", "crop": None, "gap": 2},
                                 "goal_level": [0.2, -0.3, 0.1]})
    rigs = ("r1", "r2")
    procs.start("reward", "run", "reward", "--model", str(model_file), "--device", "cpu", "--rigs", ",".join(rigs),
                "--batch-window", "20")
    imgs = {rig: frames(6, seed) for seed, rig in enumerate(rigs, start=3)}
    with Bus(BusSettings.loopback(procs.port, rig="observer")) as bus:
        streamed: dict[tuple[str, int], list[float]] = {}
        lock = threading.Lock()

        def keep(rig, m):
            with lock:
                streamed[rig, m.seq_b[0]] = m.r

        for rig in rigs:
            bus.subscribe(K.reward_vector(rig), RewardVector, lambda m, k, rig=rig: keep(rig, m))
            assert wait_for(lambda rig=rig: bus.alive_now(K.alive_of(rig, "reward")), 30), procs.log("reward")
        pubs = {rig: bus.publisher(K.camera_frame(rig, "main")) for rig in rigs}

        def held(rig, seq):
            one = RewardPairQuery(cameras=["main"], seq_a=[seq], seq_b=[seq])
            return bus.query(K.reward_pair(rig), one, RewardPairReply, timeout=5).ok

        for i in range(6):  # the rigs' frames back to back: within one batch window
            seqs = {rig: pubs[rig].put_frame("main", imgs[rig][i]) for rig in rigs}
            for rig, seq in seqs.items():
                assert wait_for(lambda rig=rig, seq=seq: held(rig, seq), 10), f"{rig} frame {seq} never held"
        local = TaskFunctionRunner.from_file(model_file, device="cpu")
        for rig in rigs:
            reply = bus.query(K.reward_pair(rig), RewardPairQuery(cameras=["main", "main"], seq_a=[1, 2], seq_b=[5, 6]),
                              RewardPairReply, timeout=5)
            assert reply.ok, reply.error
            expected = np.concatenate([local.reward(imgs[rig][0], imgs[rig][4]), local.reward(imgs[rig][1], imgs[rig][5])])
            np.testing.assert_allclose(reply.r, expected, atol=1e-5)
            if input == "state":
                gap = local.to_goal_prepped(np.stack([local.prep(imgs[rig][4]), local.prep(imgs[rig][5])])).ravel()
                np.testing.assert_allclose(reply.to_goal, gap, atol=1e-5)
        assert wait_for(lambda: len(streamed) >= 8, 10), streamed
        for rig in rigs:
            for seq in range(3, 7):
                np.testing.assert_allclose(streamed[rig, seq], local.reward(imgs[rig][seq - 3], imgs[rig][seq - 1]), atol=1e-5)
        assert not np.allclose(streamed["r1", 3], streamed["r2", 3])  # each rig scored from its own frames


def test_the_service_serves_an_ensemble_file_as_its_members_mean(procs, tmp_path):
    import torch

    from services.reward.model import TaskFunction, open_runner, save_ensemble

    inp = {"size": 32, "colour": "rgb", "crop": None, "gap": 2}
    members = []
    for seed, level in ((0, [0.2, 0.0, -0.1]), (1, [0.0, 0.3, 0.1])):
        torch.manual_seed(seed)
        members.append((TaskFunction(d=3, in_channels=3, size=32, input="state"),
                        {"task": "stack_blocks", "input": inp, "goal_level": level}))
    path = save_ensemble(tmp_path / "ens.safetensors", members, {"task": "stack_blocks", "input": inp})
    procs.start("reward", "run", "reward", "--model", str(path), "--camera", "main", "--device", "cpu")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        assert wait_for(lambda: bus.alive_now(K.alive_of(bus.rig, "reward")), 30), procs.log("reward")
        pub = bus.publisher(K.camera_frame(bus.rig, "main"))
        imgs = frames(2, 3)
        for img in imgs:
            seq = pub.put_frame("main", img)
            one = RewardPairQuery(cameras=["main"], seq_a=[seq], seq_b=[seq])
            assert wait_for(lambda one=one: bus.query(K.reward_pair(bus.rig), one, RewardPairReply, timeout=5).ok, 10)
        reply = bus.query(K.reward_pair(bus.rig), RewardPairQuery(cameras=["main"], seq_a=[1], seq_b=[2]),
                          RewardPairReply, timeout=5)
    assert reply.ok, reply.error
    local = open_runner(path, device="cpu")
    pa, pb = local.prep(imgs[0])[None], local.prep(imgs[1])[None]
    np.testing.assert_allclose(reply.r, local.rewards_prepped(pa, pb)[0], atol=1e-5)
    np.testing.assert_allclose(reply.to_goal, local.to_goal_prepped(pb)[0], atol=1e-5)
    # before the tanh: the members' mean of goal level - potential (the potential servo's error)
    np.testing.assert_allclose(reply.level_gap, (local.goal_level - local.potentials_prepped(pb)[0]).mean(0), atol=1e-5)
    single = [open_runner(path, device="cpu").members[i].rewards_prepped(pa, pb)[0] for i in (0, 1)]
    assert not np.allclose(reply.r, single[0], atol=1e-4)  # the mean, not the first member alone
