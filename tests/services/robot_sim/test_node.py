"""robot-sim through the real bus: info, clamping, rejection, no motion before a command, watchdog."""

import threading
import time

import msgpack
import numpy as np
import pytest
from procs import wait_for

from schemas import JointCommand, JointState, RobotInfo, SceneRef, SimReset, WorldState, encode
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
    yield from start_lockstep_robot(procs)


@pytest.fixture
def resettable_robot(procs):
    yield from start_lockstep_robot(procs, "--allow-reset")


def start_lockstep_robot(procs, *extra):
    procs.start("robot", "run", "robot-sim", "--robot", "arm6", "--task", "stack_blocks", "--clock", "lockstep",
                "--max-step", "0.1", *extra)
    bus = Bus(BusSettings.loopback(procs.port, rig=procs.rig))
    w = Watcher(bus, "arm6")
    assert wait_for(lambda: w.states, 30), procs.log("robot")
    yield bus, w
    bus.close()


def forged(q, *, seq: int, stamp_ns: int, session: str = "test", robot: str = "arm6") -> bytes:
    """A command as a hostile peer would write it: seq and stamp chosen, not assigned by a Publisher."""
    msg = JointCommand(session=session, robot=robot, q=list(q))
    msg.seq, msg.stamp_ns = seq, stamp_ns
    return encode(msg)


def test_info_and_clamped_command_reports_what_was_applied(lockstep_robot):
    bus, w = lockstep_robot
    info = bus.query(K.robot_info(bus.rig, "arm6"), None, RobotInfo)
    assert info.dof == 6 and info.task_joints == ["j1", "j2", "j3"] and info.task_dof == 3
    start = np.array(w.last().q)
    pub = bus.publisher(K.robot_command(bus.rig, "arm6"))
    target = start.copy()
    target[0] += 1.0  # far beyond the 0.1 max step
    target[1] = info.upper[1] + 5  # beyond the joint limit
    sent = pub.put(JointCommand(session="test", robot="arm6", q=target.tolist()))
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
    time.sleep(1.0)  # an observation window: no motion before the first valid command
    assert np.allclose(w.last().q, start, atol=1e-9)
    pub = bus.publisher(K.robot_command(bus.rig, "arm6"))
    pub.put(JointCommand(session="test", robot="arm6", q=[0.1, 0.2]))  # wrong joint count
    nan = {"_v": 1, "_t": "JointCommand", "seq": 99, "stamp_ns": time.time_ns(), "robot": "arm6", "q": [float("nan")] * 6}
    pub.put_bytes(msgpack.packb(nan))  # NaN: refused at decode
    stale = JointCommand(session="test", robot="arm6", q=(start + 0.05).tolist())
    stale.seq, stale.stamp_ns = 100, time.time_ns() - int(10e9)
    pub.put_bytes(encode(stale))  # 10 s old
    assert wait_for(lambda: w.last().rejected >= 2, 5)
    time.sleep(0.7)  # an observation window: none of them is applied late
    st = w.last()
    assert st.applied_seq == -1 and np.allclose(st.q, start, atol=1e-9)


def test_watchdog_holds_when_commands_stop_mid_motion(procs):
    procs.start("robot", "run", "robot-sim", "--clock", "realtime", "--max-step", "0.3", "--watchdog", "0.15")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        w = Watcher(bus, "arm6")
        assert wait_for(lambda: w.states, 30), procs.log("robot")
        pub = bus.publisher(K.robot_command(bus.rig, "arm6"))
        assert wait_for(lambda: pub._pub.matching_status.matching, 30), procs.log("robot")  # the robot listens
        start = np.array(w.last().q)
        q = start.copy()
        q[0] += 0.3  # takes the servos ~1 s: the watchdog fires first
        pub.put(JointCommand(session="test", robot="arm6", q=q.tolist()))
        assert wait_for(lambda: w.last().holding, 3), procs.log("robot")
        held = np.array(w.last().q)
        assert 0.0 < held[0] - start[0] < 0.3  # stopped part way
        time.sleep(0.5)  # an observation window: nothing to wait for while it holds
        assert abs(w.last().q[0] - held[0]) < 0.02  # and stays
        assert "holding position" in procs.log("robot")


def test_unstamped_future_and_misaddressed_commands_do_not_move_the_robot(lockstep_robot):
    bus, w = lockstep_robot
    start = np.array(w.last().q)
    pub = bus.publisher(K.robot_command(bus.rig, "arm6"))
    now = time.time_ns()
    pub.put_bytes(forged(start + 0.05, seq=1, stamp_ns=0))  # no stamp: passed the age check before
    pub.put_bytes(forged(start + 0.05, seq=2, stamp_ns=now + 3600 * 10**9))  # an hour ahead
    pub.put_bytes(forged(start + 0.05, seq=3, stamp_ns=now, robot="gantry3"))  # names another robot
    assert wait_for(lambda: w.last().rejected >= 3, 5), w.last()
    time.sleep(0.5)  # an observation window: none of them is applied late
    st = w.last()
    assert st.rejected == 3 and st.applied_seq == -1 and np.allclose(st.q, start, atol=1e-9)
    sent = pub.put(JointCommand(session="test", robot="arm6", q=(start + 0.05).tolist()))
    assert wait_for(lambda: w.last().applied_seq == sent.seq and w.last().settled, 10)  # and it still obeys


def test_one_huge_seq_does_not_lock_out_the_controller(lockstep_robot, procs):
    bus, w = lockstep_robot
    start = np.array(w.last().q)
    ctl = bus.publisher(K.robot_command(bus.rig, "arm6"))
    sent = ctl.put(JointCommand(session="ctl", robot="arm6", q=(start + 0.02).tolist()))
    assert wait_for(lambda: w.last().applied_seq == sent.seq and w.last().settled, 10)
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as hostile:  # another peer, its own Zenoh session
        pub = hostile.publisher(K.robot_command(bus.rig, "arm6"))

        def evil_refused():  # puts of a session just opened may go before it has found the robot: send until one lands
            pub.put_bytes(forged(start + 0.04, seq=2**63 - 1, stamp_ns=time.time_ns(), session="evil"))
            return wait_for(lambda: w.last().rejected > 0, 0.5)

        assert wait_for(evil_refused, 10), w.last()
        pub.put_bytes(forged(start + 0.04, seq=2**63 - 1, stamp_ns=time.time_ns(), session="ctl"))  # forges ours
        assert wait_for(lambda: w.last().applied_seq == 2**63 - 1, 10), w.last()
    for dq in (0.06, 0.08):  # the controller's next commands, in its own order, still move the robot
        sent = ctl.put(JointCommand(session="ctl", robot="arm6", q=(start + dq).tolist()))
        assert wait_for(lambda s=sent: w.last().applied_seq == s.seq and w.last().settled, 10), w.last()
        assert w.last().session == "ctl" and np.allclose(w.last().q, start + dq, atol=1e-3)
    assert "obeys session 'ctl'" in procs.log("robot")  # the forger's own session was refused


def test_reset_is_refused_unless_enabled(lockstep_robot):
    from services.bus import RemoteError

    bus, w = lockstep_robot
    with pytest.raises(RemoteError, match="reset is disabled.*--allow-reset"):
        bus.query(K.robot_reset(bus.rig, "arm6"), SimReset(seed=5), JointState, timeout=10)
    info = bus.query(K.robot_info(bus.rig, "arm6"), None, RobotInfo)  # still serving
    assert info.watchdog_s == 0  # lockstep: no watchdog, no repeats needed


def test_reset_starts_over_from_the_seeded_pose(resettable_robot):
    bus, w = resettable_robot
    a = bus.query(K.robot_reset(bus.rig, "arm6"), SimReset(seed=5), JointState, timeout=10)
    pub = bus.publisher(K.robot_command(bus.rig, "arm6"))
    moved = np.array(a.q) + 0.05
    sent = pub.put(JointCommand(session="test", robot="arm6", q=moved.tolist()))
    assert wait_for(lambda: w.last().applied_seq == sent.seq and w.last().settled, 10)
    b = bus.query(K.robot_reset(bus.rig, "arm6"), SimReset(seed=5), JointState, timeout=10)
    assert np.allclose(a.q, b.q) and b.applied_seq == -1
    c = bus.query(K.robot_reset(bus.rig, "arm6"), SimReset(seed=6), JointState, timeout=10)
    assert not np.allclose(a.q, c.q)
    # command seqs start over after a reset (a new controller run counts from 1 again)
    sent = bus.publisher(K.robot_command(bus.rig, "arm6")).put(JointCommand(session="test", robot="arm6", q=moved.tolist()))
    assert sent.seq == 1 and wait_for(lambda: w.last().applied_seq == 1 and w.last().settled, 10)


def test_repeats_keep_a_long_move_going_and_their_end_holds_it(procs):
    """A controller repeats its command while the robot moves (JointCommand): no hold however long the
    move takes; once the repeats stop (the controller died) the robot holds within its watchdog."""
    procs.start("robot", "run", "robot-sim", "--clock", "realtime", "--max-step", "0.6", "--watchdog", "0.3")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        w = Watcher(bus, "arm6")
        assert wait_for(lambda: w.states, 30), procs.log("robot")
        info = bus.query(K.robot_info(bus.rig, "arm6"), None, RobotInfo)
        assert info.watchdog_s == pytest.approx(0.3)
        pub = bus.publisher(K.robot_command(bus.rig, "arm6"))
        start = np.array(w.last().q)
        q = start.copy()
        q[0] += 0.6  # several times the watchdog to settle
        sent = pub.put(JointCommand(session="ctl", robot="arm6", q=q.tolist()))
        t0 = time.monotonic()
        while not (w.last().applied_seq == sent.seq and w.last().settled) and time.monotonic() - t0 < 10:
            time.sleep(info.watchdog_s / 3)
            pub.repeat(sent)
        took = time.monotonic() - t0
        st = w.last()
        assert st.settled and not st.holding and abs(st.q[0] - q[0]) < 1e-3, st
        assert took > 2 * info.watchdog_s  # the move really outlasted the watchdog
        assert "holding position" not in procs.log("robot")

        q[0] -= 0.6
        sent = pub.put(JointCommand(session="ctl", robot="arm6", q=q.tolist()))
        t_dead = time.monotonic()  # no repeat after this command: the controller is gone
        assert wait_for(lambda: w.last().holding, 3), procs.log("robot")
        held_after = time.monotonic() - t_dead
        assert held_after < 1.0 and 0.0 < start[0] + 0.6 - w.last().q[0] < 0.6  # held part way, within 1 s


def test_an_object_behind_the_main_camera_gives_a_state_without_pixels_not_a_crash():
    """scene.project gives NaN behind the camera; that once failed WorldState's validation and took the
    robot service down mid-evaluation. The state now says there is no pixel truth (a miss for every judge)."""
    from services.robot_sim.node import pixel_truth
    from services.scene.scene import Errors

    nan = float("nan")
    behind = Errors(pixel=nan, metric_m=0.31, object_px=(nan, nan), goal_px=(290.0, 301.0), angle_deg=0.0)
    scene = SceneRef(robot="arm6", task="stack_blocks", seed=0)
    w = WorldState(scene=scene, sim_time=0.0, qpos=[0.0] * 6, **pixel_truth(behind))
    assert w.pixel_error is None and w.object_px == [] and w.goal_px == [] and w.error_3d_m == pytest.approx(0.31)
    seen = Errors(pixel=12.5, metric_m=0.02, object_px=(280.0, 300.0), goal_px=(290.0, 301.0), angle_deg=0.0)
    assert WorldState(scene=scene, sim_time=0.0, qpos=[0.0] * 6, **pixel_truth(seen)).pixel_error == 12.5
