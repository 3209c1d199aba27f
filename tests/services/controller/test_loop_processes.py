"""The closed loop through real processes: robot-sim, camera and controller on a private bus."""

import subprocess
import sys
import threading
import time

import pytest
from procs import wait_for

from schemas import ControllerStatus, JointCommand
from schemas import keys as K
from schemas.tasks import SUCCESS_PX
from services.bus import Bus, BusSettings

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def goal_videos(tmp_path_factory) -> dict[str, str]:
    """Teaching by showing, as a user would: one demonstration seen by main and left; its last
    frame in each shows the goal. Camera -> video."""
    out = tmp_path_factory.mktemp("goal")
    done = subprocess.run([sys.executable, "-m", "tools.demos", "generate", "--task", "stack_blocks", "--count", "1",
                           "--out", str(out), "--carrier", "gripper-tool", "--cameras", "main,left", "--codec", "lossless"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return {"main": str(out / "demo_000.avi"), "left": str(out / "demo_000_left.avi")}


@pytest.fixture(scope="module")
def goal_video(goal_videos) -> str:
    return goal_videos["main"]


def wait_up(bus: Bus, procs, robot: str = "arm6", cameras: tuple[str, ...] = ("main",)) -> None:
    """Until the robot's and the cameras' liveliness tokens reach this test's session."""
    want = {K.alive(bus.rig, "robot", robot)} | {K.alive(bus.rig, "camera", c) for c in cameras}
    up = lambda: want <= set(bus.alive_now(K.alive_all(bus.rig), timeout=0.5))  # noqa: E731
    assert wait_for(up, 60), f"not all up of {sorted(want)}"


class StatusLog:
    def __init__(self, bus: Bus):
        self.items: list[ControllerStatus] = []
        self.commands: list[tuple[float, JointCommand, str]] = []
        self.lock = threading.Lock()
        bus.subscribe(K.controller_status(bus.rig), ControllerStatus, lambda m, k: self._add(self.items, m))
        bus.subscribe(K.robot_commands(bus.rig), JointCommand, lambda m, k: self._add(self.commands, (time.monotonic(), m, k)))

    def _add(self, where, item):
        with self.lock:
            where.append(item)

    def phases(self) -> list[str]:
        with self.lock:
            return [s.phase for s in self.items]

    def last(self) -> ControllerStatus | None:
        with self.lock:
            return self.items[-1] if self.items else None


def test_engineered_loop_shrinks_the_error(procs, goal_video):
    procs.start("robot", "run", "robot-sim", "--robot", "arm6", "--task", "stack_blocks", "--seed", "2", "--clock", "lockstep")
    procs.start("camera", "run", "camera", "--source", "sim", "--fps", "0")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        log = StatusLog(bus)
        wait_up(bus, procs)
        ctl = procs.start("controller", "run", "controller", "--task-function", "engineered", "--once", "--max-steps", "40",
                          "--goal-image", goal_video)
        assert ctl.wait(240) == 0, procs.log("controller")
        assert wait_for(lambda: "done" in log.phases(), 5), procs.log("controller")
    done = next(s for s in log.items if s.phase == "done")
    summary = done.summary
    # one-sided J0: 3 joints, and the move back unless it was folded into the first step
    assert summary is not None and summary.j0_moves in (3, 4)
    assert summary.move_kinds["probe"] == summary.j0_moves and summary.moves == sum(summary.move_kinds.values())
    assert summary.probe_kinds == {"j0": summary.j0_moves}  # carried through the status message
    assert summary.pixel_error < 0.5 * summary.start_pixel_error, summary
    if summary.stop_reason == "converged":  # a convergence claim is checked against the ground truth
        assert summary.pixel_error < SUCCESS_PX, summary
    assert "estimating" in log.phases() and "servoing" in log.phases()


@pytest.mark.parametrize("cameras", [("main",), ("main", "left")])
def test_hot_swap_holds_then_adopts_the_other_robot(procs, goal_videos, cameras):
    """arm6 killed mid-servo, gantry3 (another geometry: a Cartesian gantry) started in its place:
    the controller holds, re-estimates J0 for the new robot with every camera, and ends at the goal."""
    procs.start("arm6", "run", "robot-sim", "--robot", "arm6", "--task", "stack_blocks", "--seed", "4", "--clock", "lockstep")
    for cam in cameras:
        procs.start(f"camera-{cam}", "run", "camera", "--source", "sim", "--camera", cam, "--fps", "0")
    goals = [arg for cam in cameras for arg in ("--goal-image", goal_videos[cam])]
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        log = StatusLog(bus)
        wait_up(bus, procs, cameras=cameras)
        procs.start("controller", "run", "controller", "--task-function", "engineered", "--max-steps", "40",
                    *[a for cam in cameras for a in ("--camera", cam)], *goals)
        assert wait_for(lambda: any(s.phase == "servoing" and s.step >= 1 for s in log.items), 120), procs.log("controller")
        procs.kill("arm6")
        t_kill = time.monotonic()
        assert wait_for(lambda: "holding" in log.phases(), 10), procs.log("controller")
        holding = next(s for s in log.items if s.phase == "holding")
        assert holding.stop_reason == "robot_lost"
        time.sleep(1.0)  # not a synchronisation: the window in which a late command would show
        # no command to the lost robot after it went (one in flight at the kill may land just after)
        late = [c for t, c, k in log.commands if t > t_kill + 0.5 and "/arm6/" in k]
        assert not late
        n_before = len(log.items)
        procs.start("gantry3", "run", "robot-sim", "--robot", "gantry3", "--task", "stack_blocks", "--seed", "4",
                    "--clock", "lockstep")
        assert wait_for(lambda: any(s.phase == "done" and s.robot == "gantry3" for s in log.items[n_before:]), 240), \
            procs.log("controller")
    after = log.items[n_before:]
    assert any(s.phase == "estimating" and s.robot == "gantry3" for s in after)  # J0 re-estimated for the new robot
    done = next(s for s in after if s.phase == "done")
    summary = done.summary
    assert summary is not None and summary.j0_moves == 4 and summary.j0_source == "probes"  # no warm start
    # The final ground truth after the swap: the new robot ends at the goal (a `converged` far off
    # the goal was once seen with the geometric guess of the goal).
    assert summary.stop_reason == "converged" and summary.pixel_error < SUCCESS_PX, summary
    assert summary.pixel_error < 0.5 * summary.start_pixel_error, summary
    assert any("/gantry3/" in k for _, _, k in log.commands)


def test_hostile_commands_neither_stop_the_servo_nor_move_the_robot(procs):
    """- One command with seq 2**63-1 used to make the robot refuse the controller for good (issue: seq lockout).
    - The session id is on the bus (JointState, every command); it used to be all a peer needed to move
      the robot under the controller's name (issue: forgeable identity). Now the controller signs: a
      copied session with other targets, or a real command with its targets changed, is refused."""
    from schemas import Health, JointState, encode

    procs.start("robot", "run", "robot-sim", "--robot", "arm6", "--task", "stack_blocks", "--seed", "2", "--clock", "lockstep")
    procs.start("camera", "run", "camera", "--source", "sim", "--fps", "0")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus, \
            Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as hostile:
        log = StatusLog(bus)
        states: list[JointState] = []
        health: list[Health] = []
        bus.subscribe(K.robot_state(bus.rig, "arm6"), JointState, lambda m, k: states.append(m))
        bus.subscribe(K.service_health(bus.rig, "robot.arm6"), Health, lambda m, k: health.append(m))
        wait_up(bus, procs)
        ctl = procs.start("controller", "run", "controller", "--task-function", "engineered", "--once", "--max-steps", "20")
        assert wait_for(lambda: any(s.phase == "servoing" and s.step >= 1 for s in log.items), 120), procs.log("controller")
        pub = hostile.publisher(K.robot_command(bus.rig, "arm6"))
        st, real = states[-1], log.commands[-1][1]
        assert real.session == st.session and real.session.startswith("k.") and len(real.sig) == 64
        far = [x + 0.3 for x in st.q]
        copied = JointCommand(session=st.session, robot="arm6", q=far, seq=10**9, stamp_ns=time.time_ns())
        tampered = real.model_copy(update={"q": far, "seq": 10**9 + 1, "stamp_ns": time.time_ns()})
        huge = JointCommand(session="evil", robot="arm6", q=st.q, seq=2**63 - 1, stamp_ns=time.time_ns())
        for cmd in (huge, copied, tampered):
            pub.put_bytes(encode(cmd))
        forged = lambda: sum(c.count for c in health[-1].rejected if c.reason == "bad_signature") if health else 0  # noqa: E731
        assert wait_for(lambda: forged() == 2, 10), health[-1:]
        assert "not signed by the key of session" in health[-1].last_error  # the robot says why
        assert ctl.wait(240) == 0, procs.log("controller")
    assert "done" in log.phases() and "error" not in log.phases(), procs.log("controller")
    assert {s.applied_seq for s in states}.isdisjoint({10**9, 10**9 + 1, 2**63 - 1})  # no forgery moved the robot
    assert "obeys session" in procs.log("robot")  # the foreign session was refused while the controller drove


def test_realtime_moves_complete_without_a_hold_and_a_killed_controller_is_held_within_1s(procs):
    """The controller repeats its command while the robot moves (issue: the 0.5 s watchdog fired on about
    half of all moves); the robot still holds within its watchdog once the controller is gone."""
    from schemas import JointState

    procs.start("robot", "run", "robot-sim", "--robot", "arm6", "--task", "stack_blocks", "--seed", "2", "--clock", "realtime")
    procs.start("camera", "run", "camera", "--source", "sim")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        log = StatusLog(bus)
        states: list[tuple[float, JointState]] = []
        bus.subscribe(K.robot_state(bus.rig, "arm6"), JointState, lambda m, k: states.append((time.monotonic(), m)))
        wait_up(bus, procs)
        procs.start("controller", "run", "controller", "--task-function", "engineered", "--max-steps", "40")
        assert wait_for(lambda: any(s.phase == "servoing" and s.step >= 2 for s in log.items), 180), procs.log("controller")
        moves = len({c.seq for _, c, _ in log.commands})
        assert moves >= 5 and "holding position" not in procs.log("robot"), procs.log("robot")
        assert wait_for(lambda: not states[-1][1].settled, 10)  # mid-move
        procs.kill("controller")
        t_kill = time.monotonic()
        assert wait_for(lambda: states[-1][1].holding or states[-1][1].settled, 3), states[-1]
        stopped_s = time.monotonic() - t_kill
        print(f"{moves} realtime moves without a hold; after kill -9 mid-move the robot "
              f"{'held' if states[-1][1].holding else 'settled'} in {stopped_s:.2f} s")
        assert stopped_s < 1.0
        q = states[-1][1].q
        time.sleep(1.0)  # the window in which a held robot would drift
        assert max(abs(a - b) for a, b in zip(states[-1][1].q, q, strict=True)) < 0.01  # and stays


def test_the_controller_waits_for_a_late_reward_service_and_starts_over_after_its_restart(procs, model_file):
    """Issue: a controller that found the robot before the reward service failed its first pair query and
    stayed failed. Now it waits for the peers it needs, says so, and recovers when one restarts."""
    procs.start("robot", "run", "robot-sim", "--robot", "arm6", "--task", "stack_blocks", "--seed", "2", "--clock", "lockstep")
    procs.start("camera", "run", "camera", "--source", "sim", "--fps", "0")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        log = StatusLog(bus)
        procs.start("controller", "run", "controller", "--max-steps", "200")
        waiting = lambda: [s for s in log.items if s.phase == "waiting_peers"]  # noqa: E731
        assert wait_for(lambda: any("reward service" in s.message for s in waiting()), 60), procs.log("controller")
        time.sleep(1.0)  # the window in which a controller that did not wait would start
        assert "estimating" not in log.phases()  # nothing moves without the reward service
        reward = ["run", "reward", "--model", str(model_file), "--device", "cpu"]
        procs.start("reward", *reward)
        assert wait_for(lambda: any(s.phase in ("estimating", "servoing") and s.step >= 0 for s in log.items), 60), \
            procs.log("controller")
        n = len(log.items)
        procs.kill("reward")
        assert wait_for(lambda: any(s.phase == "waiting_peers" for s in log.items[n:]), 20), procs.log("controller")
        n = len(log.items)
        procs.start("reward", *reward)
        assert wait_for(lambda: any(s.phase == "estimating" for s in log.items[n:]), 60), procs.log("controller")
    assert "error" not in log.phases(), procs.log("controller")
