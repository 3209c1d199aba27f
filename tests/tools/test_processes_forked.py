"""Services as children of the fork server (tools.processes.Processes(forked=True)), as the evaluation
starts a row's services: each a process of its own that logs, stops cleanly on SIGTERM and dies on SIGKILL."""

import os

from services.runtime import wait_until
from tools.processes import Processes


def test_a_forked_service_runs_logs_and_stops_cleanly(tmp_path, free_port):
    procs = Processes(tmp_path, port=free_port, rig="forked", forked=True, OMP_NUM_THREADS="1")
    try:
        robot = procs.start("robot-sim", "run", "robot-sim", "--task", "stack_blocks", "--clock", "lockstep")
        assert robot.pid != os.getpid() and robot.poll() is None
        assert wait_until(lambda: "lockstep clock" in procs.log("robot-sim"), 60), procs.tail("robot-sim")
        assert procs.dead() == []
        procs.stop("robot-sim")
        assert robot.poll() == 0 and "robot-sim stopped" in procs.log("robot-sim")
    finally:
        procs.stop()


def test_a_forked_service_that_fails_shows_as_dead_with_its_error(tmp_path, free_port):
    procs = Processes(tmp_path, port=free_port, rig="forked", forked=True)
    try:
        bad = procs.start("robot-sim", "run", "robot-sim", "--task", "no_such_task")
        assert wait_until(lambda: procs.dead() == ["robot-sim"], 60)
        assert bad.poll() != 0 and "no_such_task" in procs.log("robot-sim")
        other = procs.start("camera", "run", "camera", "--source", "sim", "--fps", "0")
        procs.kill("camera")  # a crash, as the hot-swap tests stage it
        assert other.poll() == -9
    finally:
        procs.stop()
