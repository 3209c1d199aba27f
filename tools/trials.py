"""Run servo trials through the real services: one stack of processes, many seeded trials.

robot-sim (lockstep), camera(s) and reward start once; the controller once per task-function
setting. A trial: reset the robot to a seeded start (SimReset), send a start goal, follow the
controller's status until it is done, keep the per-move curve and the first and last frames.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from schemas import ControllerStatus, Frame, JointState, ServoGoal, SimReset
from schemas import keys as K
from services.bus import Bus, BusSettings, free_loopback_port

ROOT = Path(__file__).resolve().parents[1]



class TrialError(RuntimeError):
    """A service died or a trial did not finish in time."""


@dataclass
class Trial:
    seed: int
    controller: str
    summary: dict
    curve: list[dict] = field(default_factory=list)  # per move: step, phase, accumulated reward, errors
    first_frame: np.ndarray | None = None
    last_frame: np.ndarray | None = None

    def success_px(self, limit: float = 20.0) -> bool:
        return self.summary.get("pixel_error") is not None and self.summary["pixel_error"] < limit

    def success_3d(self, limit_m: float = 0.01) -> bool:
        return self.summary.get("error_3d_m") is not None and self.summary["error_3d_m"] < limit_m


class ServiceStack:
    def __init__(self, log_dir: Path, *, robot: str = "arm6", task: str = "stack_blocks", variation: str | None = None,
                 cameras: tuple[str, ...] = ("main",), model: Path | dict[str, Path] | None = None, rig: str = "trials",
                 port: int | None = None, clock: str = "lockstep"):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.robot, self.task, self.variation, self.cameras, self.model = robot, task, variation, cameras, model
        self.clock = clock
        self.port = port or free_loopback_port()
        self.rig = rig
        self.procs: dict[str, subprocess.Popen] = {}
        self.bus: Bus | None = None
        self._lock = threading.Lock()
        self._status: list[ControllerStatus] = []
        self._frame: Frame | None = None
        self._controller_args: list[str] = []

    # -- processes -------------------------------------------------------------------------
    def _start(self, name: str, *args: str) -> None:
        log = open(self.log_dir / f"{name}.log", "a")
        env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
        self.procs[name] = subprocess.Popen([sys.executable, "-m", "tools.cli", "run", *args, "--port", str(self.port),
                                             "--rig", self.rig], stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, env=env)

    def _stop(self, name: str) -> None:
        proc = self.procs.pop(name, None)
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()

    def _wait_alive(self, service: str, timeout: float = 60.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.bus.alive_now(K.alive_of(self.rig, service), timeout=0.5):
                return
            for name, proc in self.procs.items():
                if proc.poll() is not None:
                    raise TrialError(f"{name} exited with {proc.returncode}; see {self.log_dir / (name + '.log')}")
        raise TrialError(f"{service} did not come up within {timeout:.0f} s; see the logs in {self.log_dir}")

    def __enter__(self) -> ServiceStack:
        self.bus = Bus(BusSettings.loopback(self.port, rig=self.rig), service="trials")
        self.bus.subscribe(K.controller_status(self.rig), ControllerStatus, self._on_status)
        self.bus.subscribe(K.camera_frame(self.rig, self.cameras[0]), Frame, self._on_frame)
        robot_args = ["robot-sim", "--robot", self.robot, "--task", self.task, "--clock", self.clock]
        if self.variation:
            robot_args += ["--variation", self.variation]
        self._start("robot-sim", *robot_args)
        for cam in self.cameras:
            fps = "0" if self.clock == "lockstep" else "30"  # lockstep: render every world state
            self._start(f"camera-{cam}", "camera", "--source", "sim", "--camera", cam, "--fps", fps)
        if self.model is not None:
            cams = [a for c in self.cameras for a in ("--camera", c)]
            # one model for every camera, or one per camera ({camera: path})
            models = ([a for c, m in self.model.items() for a in ("--model", f"{c}={m}")] if isinstance(self.model, dict)
                      else ["--model", str(self.model)])
            self._start("reward", "reward", *models, *cams)
        self._wait_alive("robot")
        for _ in self.cameras:
            self._wait_alive("camera")
        if self.model is not None:
            self._wait_alive("reward")
        return self

    def __exit__(self, *exc) -> None:
        for name in list(self.procs):
            self._stop(name)
        if self.bus is not None:
            self.bus.close()

    def use_controller(self, task_function: str, *extra: str) -> None:
        """(Re)start the controller with these options; it waits for start goals."""
        args = ["controller", "--task-function", task_function, "--task", self.task, "--no-autostart", *extra]
        args += [a for c in self.cameras for a in ("--camera", c)]
        if args == self._controller_args and "controller" in self.procs:
            return
        self._stop("controller")
        self._start("controller", *args)
        self._controller_args = args
        self._wait_alive("controller")

    # -- callbacks -------------------------------------------------------------------------
    def _on_status(self, msg: ControllerStatus, _k: str) -> None:
        with self._lock:
            self._status.append(msg)

    def _on_frame(self, msg: Frame, _k: str) -> None:
        self._frame = msg

    def _latest_image(self) -> np.ndarray | None:
        f = self._frame
        return None if f is None else np.array(f.image())

    # -- trials ----------------------------------------------------------------------------
    def run_trial(self, seed: int, timeout: float = 600.0) -> Trial:
        robot_id = Path(self.robot).stem
        self.bus.query(K.robot_reset(self.rig, robot_id), SimReset(seed=seed), JointState, timeout=15)
        time.sleep(0.3)  # the camera renders the reset state
        first = self._latest_image()
        with self._lock:
            self._status.clear()
        self.bus.publisher(K.controller_goal(self.rig)).put(ServoGoal(action="start"))
        end = time.monotonic() + timeout
        while True:
            with self._lock:
                final = next((s for s in self._status if s.phase in ("done", "error")), None)
                moves = list(self._status)
            if final is not None:
                break
            if time.monotonic() > end:
                raise TrialError(f"trial {seed} did not finish within {timeout:.0f} s")
            dead = [n for n, p in self.procs.items() if p.poll() is not None]
            if dead:
                raise TrialError(f"{', '.join(dead)} died during trial {seed}; see {self.log_dir}")
            time.sleep(0.05)
        time.sleep(0.2)
        if final.phase == "error":
            summary = {"stop_reason": "error", "message": final.message, "pixel_error": final.pixel_error,
                       "error_3d_m": final.error_3d_m}
        else:
            summary = json.loads(final.message)
        curve = [{"step": s.step, "phase": s.phase, "accumulated_reward": s.accumulated_reward,
                  "pixel_error": s.pixel_error, "error_3d_m": s.error_3d_m} for s in moves if s.phase in ("estimating", "servoing")]
        return Trial(seed=seed, controller=self._controller_args[2], summary=summary, curve=curve,
                     first_frame=first, last_frame=self._latest_image())
