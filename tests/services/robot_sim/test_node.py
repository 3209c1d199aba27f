"""robot-sim through the real bus: info, clamping, rejection, no motion before a command, watchdog."""

import threading
import time

import msgpack
import numpy as np
import pytest
from procs import wait_for

from schemas import JointCommand, JointState, RobotInfo, WorldState
from schemas import keys as K
from services.bus import Bus, BusSettings


class Watcher:
    def __init__(self, bus: Bus, robot: str):
        self.states: list[JointState] = []
        self.worlds: list[WorldState] = []
        self.lock = threading.Lock()
        bus.subscribe(K.robot_state(bus.rig, robot), JointState, lambda m, k: self._add(self.states, m))
        bus.subscribe(K.world_state(bus.rig), WorldState, lambda m, k: self._add(self.worlds, m))

    def _add(self, where, m):
        with self.lock:
            where.append(m)

    def last(self) -> JointState:
        with self.lock:
            return self.states[-1]


@pytest.fixture
def lockstep_robot(procs):
    procs.start("robot", "run", "robot-sim", "--robot", "arm6", "--task", "stack_blocks", "--clock", "lockstep",
                "--max-step", "0.1")
    bus = Bus(BusSettings.loopback(procs.port, rig=procs.rig))
    w = Watcher(bus, "arm6")
    assert wait_for(lambda: w.states, 30), procs.log("robot")
    yield bus, w
    bus.close()


def test_info_and_clamped_command_reports_what_was_applied(lockstep_robot):
    bus, w = lockstep_robot
    info = bus.query(K.robot_info(bus.rig, "arm6"), None, RobotInfo)
    assert info.dof == 6 and info.task_joints == ["j1", "j2", "j3"] and info.task_dof == 3
    start = np.array(w.last().q)
    pub = bus.publisher(K.robot_command(bus.rig, "arm6"))
    target = start.copy()
    target[0] += 1.0  # far beyond the 0.1 max step
    target[1] = info.upper[1] + 5  # beyond the joint limit
    sent = pub.put(JointCommand(robot="arm6", q=target.tolist()))
    assert wait_for(lambda: w.last().applied_seq == sent.seq and w.last().settled, 10)
    st = w.last()
    assert st.clamped
    assert st.target[0] == pytest.approx(start[0] + 0.1)
    assert st.target[1] <= info.upper[1] and st.target[1] == pytest.approx(min(start[1] + 0.1, info.upper[1]))
    assert abs(st.q[0] - st.target[0]) < 1e-3  # settled at what was applied
    assert st.world_seq >= 0 and any(ws.seq == st.world_seq for ws in w.worlds)


def test_bad_commands_are_rejected_and_the_robot_does_not_move(lockstep_robot):
    bus, w = lockstep_robot
    start = np.array(w.last().q)
    time.sleep(1.0)
    assert np.allclose(w.last().q, start, atol=1e-9)  # no motion before the first valid command
    pub = bus.publisher(K.robot_command(bus.rig, "arm6"))
    pub.put(JointCommand(robot="arm6", q=[0.1, 0.2]))  # wrong joint count
    nan = {"_v": 1, "_t": "JointCommand", "seq": 99, "stamp_ns": time.time_ns(), "robot": "arm6", "q": [float("nan")] * 6}
    pub.put_bytes(msgpack.packb(nan))  # NaN: refused at decode
    stale = JointCommand(robot="arm6", q=(start + 0.05).tolist())
    stale.seq, stale.stamp_ns = 100, time.time_ns() - int(10e9)
    from schemas import encode

    pub.put_bytes(encode(stale))  # 10 s old
    assert wait_for(lambda: w.last().rejected >= 2, 5)
    time.sleep(0.7)
    st = w.last()
    assert st.applied_seq == -1 and np.allclose(st.q, start, atol=1e-9)


def test_watchdog_holds_when_commands_stop_mid_motion(procs):
    procs.start("robot", "run", "robot-sim", "--clock", "realtime", "--max-step", "0.3", "--watchdog", "0.15")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        w = Watcher(bus, "arm6")
        assert wait_for(lambda: w.states, 30), procs.log("robot")
        time.sleep(0.5)
        start = np.array(w.last().q)
        q = start.copy()
        q[0] += 0.3  # takes the servos ~1 s: the watchdog fires first
        bus.publisher(K.robot_command(bus.rig, "arm6")).put(JointCommand(robot="arm6", q=q.tolist()))
        assert wait_for(lambda: w.last().holding, 3), procs.log("robot")
        held = np.array(w.last().q)
        assert 0.0 < held[0] - start[0] < 0.3  # stopped part way
        time.sleep(0.5)
        assert abs(w.last().q[0] - held[0]) < 0.02  # and stays
        assert "holding position" in procs.log("robot")


def test_reset_starts_over_from_the_seeded_pose(lockstep_robot):
    from schemas import SimReset

    bus, w = lockstep_robot
    a = bus.query(K.robot_reset(bus.rig, "arm6"), SimReset(seed=5), JointState, timeout=10)
    pub = bus.publisher(K.robot_command(bus.rig, "arm6"))
    moved = np.array(a.q) + 0.05
    sent = pub.put(JointCommand(robot="arm6", q=moved.tolist()))
    assert wait_for(lambda: w.last().applied_seq == sent.seq and w.last().settled, 10)
    b = bus.query(K.robot_reset(bus.rig, "arm6"), SimReset(seed=5), JointState, timeout=10)
    assert np.allclose(a.q, b.q) and b.applied_seq == -1
    c = bus.query(K.robot_reset(bus.rig, "arm6"), SimReset(seed=6), JointState, timeout=10)
    assert not np.allclose(a.q, c.q)
    # command seqs start over after a reset (a new controller run counts from 1 again)
    sent = bus.publisher(K.robot_command(bus.rig, "arm6")).put(JointCommand(robot="arm6", q=moved.tolist()))
    assert sent.seq == 1 and wait_for(lambda: w.last().applied_seq == 1 and w.last().settled, 10)
