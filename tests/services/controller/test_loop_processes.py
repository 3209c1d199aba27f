"""The closed loop through real processes: robot-sim, camera and controller on a private bus."""

import json
import threading
import time

import pytest
from procs import wait_for

from schemas import ControllerStatus, JointCommand
from schemas import keys as K
from services.bus import Bus, BusSettings

pytestmark = pytest.mark.slow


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


def test_engineered_loop_shrinks_the_error(procs):
    procs.start("robot", "run", "robot-sim", "--robot", "arm6", "--task", "stack_blocks", "--seed", "2", "--clock", "lockstep")
    procs.start("camera", "run", "camera", "--source", "sim", "--fps", "0")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        log = StatusLog(bus)
        time.sleep(2.0)
        ctl = procs.start("controller", "run", "controller", "--task-function", "engineered", "--once", "--max-steps", "40")
        assert ctl.wait(240) == 0, procs.log("controller")
        assert wait_for(lambda: "done" in log.phases(), 5), procs.log("controller")
    done = next(s for s in log.items if s.phase == "done")
    summary = json.loads(done.message)
    assert summary["j0_moves"] == 9  # 3 joints x (-p, +2p, -p)
    assert summary["pixel_error"] < 0.5 * summary["start_pixel_error"], summary
    assert "estimating" in log.phases() and "servoing" in log.phases()


def test_hot_swap_holds_then_adopts_the_other_robot(procs):
    procs.start("arm6", "run", "robot-sim", "--robot", "arm6", "--task", "stack_blocks", "--seed", "4", "--clock", "lockstep")
    procs.start("camera", "run", "camera", "--source", "sim", "--fps", "0")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        log = StatusLog(bus)
        time.sleep(2.0)
        procs.start("controller", "run", "controller", "--task-function", "engineered", "--max-steps", "40")
        assert wait_for(lambda: any(s.phase == "servoing" and s.step >= 1 for s in log.items), 120), procs.log("controller")
        procs.kill("arm6")
        t_kill = time.monotonic()
        assert wait_for(lambda: "holding" in log.phases(), 10), procs.log("controller")
        holding = next(s for s in log.items if s.phase == "holding")
        assert holding.stop_reason == "robot_lost"
        time.sleep(1.0)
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
    summary = json.loads(done.message)
    assert summary["j0_moves"] == 9 and summary["pixel_error"] < summary["start_pixel_error"]
    assert any("/gantry3/" in k for _, _, k in log.commands)
