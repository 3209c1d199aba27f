"""A fleet: one reward service answers three simulated rigs, each from its own frames.

Each rig is a robot-sim (lockstep) and a sim camera in its own namespace; the rigs differ in
task and start pose, so the same frame seq shows a different image on each. One reward process
serves all three (`--rigs`). Also the `eyehand bench fleet` machinery on a tiny budget.
"""

import threading

import numpy as np
import pytest
from procs import Procs, wait_for

from schemas import Frame, JointCommand, JointState, RewardPairQuery, RewardPairReply, RewardVector
from schemas import keys as K
from services.bus import Bus, BusSettings
from services.reward.config import RewardSettings, parse_rigs
from services.reward.model import TaskFunctionRunner

RIGS = {"cell-a": ("stack_blocks", 0), "cell-b": ("stack_blocks", 5), "cell-c": ("plug_in", 2)}



def test_rig_list_setting_is_checked():
    assert parse_rigs(" a, b ,,c") == ["a", "b", "c"] and parse_rigs(None) == []
    with pytest.raises(ValueError, match="given more than once"):
        RewardSettings(models={}, rigs=["a", "a"])
    with pytest.raises(ValueError, match="rig name 'a/b' is invalid"):
        RewardSettings(models={}, rigs=["a/b"])


class RigWatch:
    def __init__(self, bus: Bus, rig: str):
        self.frames: dict[int, np.ndarray] = {}
        self.vectors: list[RewardVector] = []
        self.state: JointState | None = None
        self.lock = threading.Lock()
        bus.subscribe(K.camera_frame(rig, "main"), Frame, self._frame)
        bus.subscribe(K.reward_vector(rig), RewardVector, lambda m, k: self.vectors.append(m))
        bus.subscribe(K.robot_state(rig, "arm6"), JointState, lambda m, k: setattr(self, "state", m))

    def _frame(self, f: Frame, _k: str) -> None:
        with self.lock:
            self.frames[f.seq] = f.image().copy()

    def newest(self) -> int:
        with self.lock:
            return max(self.frames, default=0)


@pytest.mark.slow
def test_one_reward_service_serves_three_rigs_from_their_own_frames(procs, model_file, tmp_path):
    rigs = {rig: Procs(procs.port, rig, tmp_path) for rig in RIGS}
    try:
        procs.start("reward", "run", "reward", "--model", str(model_file), "--device", "cpu", "--rigs", ",".join(RIGS))
        for rig, (task, seed) in RIGS.items():
            rigs[rig].start(f"{rig}-robot", "run", "robot-sim", "--robot", "arm6", "--task", task, "--seed", str(seed),
                            "--clock", "lockstep")
            rigs[rig].start(f"{rig}-camera", "run", "camera", "--source", "sim", "--fps", "0", "--size", "96", "96")
        with Bus(BusSettings.loopback(procs.port, rig="observer")) as bus:
            watch = {rig: RigWatch(bus, rig) for rig in RIGS}
            for rig in RIGS:
                assert wait_for(lambda r=rig: bus.alive_now(K.alive_of(r, "reward")), 60), procs.log("reward")
            # the service streams vectors for every rig: it receives each rig's frames
            for rig, w in watch.items():
                assert wait_for(lambda w=w: w.vectors and w.state is not None, 90), rigs[rig].log(f"{rig}-camera")
            # The service got each rig's frames from the first vector's seq_a on; move the robots
            # (so consecutive frames differ) until one seq pair lies in that range on every rig.
            since = max(w.vectors[0].seq_a[0] for w in watch.values())
            pubs = {rig: bus.publisher(K.robot_command(rig, "arm6")) for rig in RIGS}

            def moved_pairs() -> list[tuple[int, int]]:
                """(a, b) pairs every rig has seen: the same seqs, different images on every rig (idle
                robots re-publish their state, so some consecutive frames are identical)."""
                newest = min(w.newest() for w in watch.values())
                return [(b - 2, b) for b in range(newest, since + 1, -1)
                        if all(b - 2 in w.frames and b in w.frames and np.any(w.frames[b - 2] != w.frames[b])
                               for w in watch.values())]

            # move the robots (so consecutive frames differ) until such a pair lies in that range
            for i in range(30):
                for rig in RIGS:
                    mark = watch[rig].newest()
                    q = np.array(watch[rig].state.q)
                    q[0] += 0.03 if i % 2 == 0 else -0.02
                    pubs[rig].put(JointCommand(session="test", robot="arm6", q=q.tolist()))
                    assert wait_for(lambda r=rig, m=mark: watch[r].newest() > m, 30), rigs[rig].log(f"{rig}-robot")
                if i >= 2 and moved_pairs():
                    break
            local = TaskFunctionRunner.from_file(model_file, device="cpu")
            pairs = moved_pairs()
            assert pairs, "no frame pair where every robot moved"
            a, b = pairs[0]
            expected = {rig: local.reward(w.frames[a], w.frames[b]) for rig, w in watch.items()}
            for rig in RIGS:
                reply = bus.query(K.reward_pair(rig), RewardPairQuery(cameras=["main"], seq_a=[a], seq_b=[b]),
                                  RewardPairReply, timeout=5)
                assert reply.ok, reply.error
                assert np.allclose(reply.r, expected[rig], atol=1e-5), (rig, reply.r, expected)
                others = [o for o in RIGS if o != rig]
                assert not any(np.allclose(reply.r, expected[o], atol=1e-5) for o in others), "answered from another rig"
            # a rig outside the fleet gets no answer
            assert not bus.alive_now(K.alive_of("cell-z", "reward"))
    finally:
        for p in rigs.values():
            p.stop_all()


def test_bench_verdicts_and_steps():
    from tools.bench_fleet import Limits, StepResult, judge, rig_counts

    assert rig_counts(10) == [1, 2, 3, 4, 6, 8, 10] and rig_counts(40)[-4:] == [20, 24, 32, 40]
    good = StepResult(rigs=4, fps_target=30, frames_expected=100, vectors=100, send_fps=30, lag_ms_p95=20,
                      queries=20, query_ms_p95=15)
    assert judge(good, Limits()) == (True, "")
    ok, why = judge(StepResult(**{**good.__dict__, "vectors": 90, "lag_ms_p95": 400}), Limits())
    assert ok is False and "10.0% frames unprocessed" in why and "lag p95 400 ms > 100" in why
    ok, why = judge(StepResult(**{**good.__dict__, "query_failures": 3}), Limits())
    assert ok is False and "3/20 pair queries failed" in why
    # the publisher alone fell short: the step says nothing about the service
    ok, why = judge(StepResult(**{**good.__dict__, "send_fps": 20}), Limits())
    assert ok is None and "publisher reached only 20.0 of 30 fps" in why


def _bench(eyehand_cmd, tmp_path, *extra):
    import json
    import subprocess

    out = subprocess.run([*eyehand_cmd, "bench", "fleet", "--max-rigs", "2", "--seconds", "1", "--size", "96",
                          "--model-size", "32", "--json", str(tmp_path / "fleet.json"), *extra],
                         capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout, json.loads((tmp_path / "fleet.json").read_text())


@pytest.mark.slow
def test_bench_fleet_cli_prints_the_figure_batched_and_not(eyehand_cmd, tmp_path):
    from tools.bench_fleet import default_window

    stdout, data = _bench(eyehand_cmd, tmp_path, "--device", "cpu")
    w = default_window()
    for window in (w, 0):
        assert (f"one reward service (cpu, 1 torch thread, batch window {window:g} ms, untrained 32 px state-input "
                f"task function (d=3)) sustains") in stdout
    assert [(p["device"], p["batch_window_ms"]) for p in data["passes"]] == [("cpu", w), ("cpu", 0)]
    for p in data["passes"]:
        assert p["steps"] and p["steps"][0]["rigs"] == 1 and p["steps"][0]["frames_sent"] > 20
        assert p["steps"][0]["processed"] > 0.5  # even a loaded machine processes most of one small rig


@pytest.mark.slow
def test_bench_fleet_on_cuda(eyehand_cmd, tmp_path):
    import torch

    if not torch.cuda.is_available():
        pytest.skip("no CUDA")
    stdout, data = _bench(eyehand_cmd, tmp_path, "--device", "cuda")
    assert "one reward service (cuda, 1 torch thread, batch window" in stdout
    assert [p["device"] for p in data["passes"]] == ["cuda", "cuda"]
    assert all(p["steps"][0]["processed"] > 0.5 for p in data["passes"])


def test_bench_fleet_defaults_to_trains_model():
    import argparse

    from tools.bench_fleet import add_arguments, parse_devices, parse_windows
    from tools.train.cli import add_arguments as train_arguments
    from tools.train.trainer import TrainSettings

    bench, train = argparse.ArgumentParser(), argparse.ArgumentParser()
    add_arguments(bench)
    train_arguments(train)
    assert bench.get_default("model_size") == train.get_default("size")
    assert bench.get_default("model_input") == TrainSettings.model_construct().input_kind
    assert parse_windows("0, 7.5") == [0.0, 7.5] and parse_devices("cpu,cuda:1") == ["cpu", "cuda:1"]


def test_bench_fleet_rejects_bad_settings(eyehand_cmd):
    import subprocess

    out = subprocess.run([*eyehand_cmd, "bench", "fleet", "--fps", "0"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--fps 0 is out of range 1..240" in out.stderr
    out = subprocess.run([*eyehand_cmd, "bench", "fleet", "--batch-window", "5,x"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--batch-window '5,x' is invalid" in out.stderr
