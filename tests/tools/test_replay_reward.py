"""Replaying a recorded run into a fresh reward service reproduces its rewards."""

import subprocess
import time

import numpy as np
import pytest
from procs import wait_for

from schemas import RewardPairQuery, RewardPairReply
from schemas import keys as K
from services.bus import Bus, BusSettings

pytestmark = pytest.mark.slow
PAIRS = [(1, 3), (2, 6), (5, 12), (4, 9)]


def rewards(bus: Bus) -> np.ndarray:
    out = []
    for a, b in PAIRS:
        reply = bus.query(K.reward_pair(bus.rig), RewardPairQuery(cameras=["main"], seq_a=[a], seq_b=[b]), RewardPairReply, timeout=5)
        assert reply.ok, reply.error
        out.append(reply.r)
    return np.array(out)


def scene_frames(n: int) -> list[np.ndarray]:
    """Real renders of the robot moving, so the rewards are not of noise."""
    from services.scene import Renderer, SceneSpec, World

    spec = SceneSpec(robot="arm6", task="stack_blocks", seed=1)
    world, renderer = World(spec), Renderer(spec, width=160, height=160)
    q0, frames = world.q, []
    for i in range(n):
        q = q0.copy()
        q[world.controlled_index] += 0.01 * i
        world.teleport(q)
        frames.append(renderer.render(world.snapshot()))
    return frames


def test_replayed_frames_give_the_recorded_rewards(procs, model_file, eyehand_cmd, tmp_path):
    bus_args = ["--port", str(procs.port), "--rig", procs.rig]
    procs.start("reward1", "run", "reward", "--model", str(model_file), "--device", "cpu")
    mcap = tmp_path / "run.mcap"
    rec = subprocess.Popen([*eyehand_cmd, "record", f"eyehand/{procs.rig}/camera/**", "-o", str(mcap), "--max-messages", "12",
                            "--duration", "60", *bus_args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        assert wait_for(lambda: bus.alive_now(K.alive_of(bus.rig, "reward")), 60), procs.log("reward1")
        line = ""
        while "recording" not in line:
            line = rec.stderr.readline()
            assert line, "recorder exited before recording"
        time.sleep(0.5)
        pub = bus.publisher(K.camera_frame(bus.rig, "main"))
        for img in scene_frames(12):
            pub.put_frame("main", img)
            time.sleep(0.05)
        live = rewards(bus)
        assert rec.wait(60) == 0, rec.stderr.read()
        procs.kill("reward1")
        procs.start("reward2", "run", "reward", "--model", str(model_file), "--device", "cpu")
        assert wait_for(lambda: bus.alive_now(K.alive_of(bus.rig, "reward")), 60), procs.log("reward2")
        out = subprocess.run([*eyehand_cmd, "replay", str(mcap), "--rate", "2", *bus_args], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr[-2000:]
        time.sleep(0.5)
        replayed = rewards(bus)
    assert np.abs(live).max() > 1e-3  # the rewards say something
    assert np.allclose(live, replayed, atol=1e-6)
