"""An in-process rig: the same World, renderer and task function as the services, without the bus.

It implements the controller's Rig protocol, so `run_servo` executes the exact step protocol
with no transport in between: fast research loops and ablations use it; `eyehand eval` and the
demo run the real services. The robot applies commands through the same CommandGate.
"""

from __future__ import annotations

import os
import time

import numpy as np

from services.controller.servo import Capture, RobotDesc, Settled, Truth
from services.robot_sim.safety import CommandGate

os.environ.setdefault("MUJOCO_GL", "egl")


class SimRig:
    def __init__(self, robot: str = "arm6", task: str = "stack_blocks", variation: str | None = None, seed: int = 0,
                 cameras: tuple[str, ...] = ("main",), runners: dict | None = None, max_step: float = 0.1,
                 size: int = 580):
        from services.scene import Renderer, SceneSpec, World

        self.spec = SceneSpec(robot=robot, task=task, variation=variation, seed=seed)
        self.world = World(self.spec)
        self.cameras = cameras
        self.renderers = {c: Renderer(self.spec, width=size, height=size) for c in cameras}
        self.runners = runners or {}
        self.gate = CommandGate(self.world.robot.name, self.world.lower, self.world.upper, max_step, max_age_s=1e9,
                                watchdog_s=1e9, clock_ns=time.time_ns)
        self._seq = 0
        self._frames: dict[int, list[np.ndarray]] = {}
        self.renders = 0
        self.last_to_goal: np.ndarray | None = None  # R(b -> goal) of the last reward, as the bus rig has it
        self.last_level_gap: np.ndarray | None = None  # goal level - potential(b), unsquashed

    def close(self) -> None:
        for r in self.renderers.values():
            r.close()

    def robot(self) -> RobotDesc:
        w = self.world
        return RobotDesc(robot=w.robot.name, joint_names=tuple(w.joint_names), lower=w.lower, upper=w.upper,
                         max_step=np.full(w.dof, self.gate.max_step), task_joints=tuple(w.task.controlled_joints))

    def q(self) -> np.ndarray:
        return self.world.q

    def move(self, q_target: np.ndarray) -> Settled:
        self._seq += 1
        gated = self.gate.admit(self.world.robot.name, "simrig", q_target, self._seq, time.time_ns(), self.world.target)
        self.world.set_target(gated.target)
        t = self.world.settle()
        return Settled(q=self.world.q, settle_s=t)

    def capture(self, with_images: bool) -> Capture:
        snap = self.world.snapshot()
        self._seq += 1
        imgs = [self.renderers[c].render(snap, camera=c, **self._render_flags(c)) for c in self.cameras]
        self.renders += len(imgs)
        self._frames = {k: v for k, v in self._frames.items() if k > self._seq - 8}
        self._frames[self._seq] = imgs
        return Capture(seqs=[self._seq] * len(self.cameras), images=imgs if with_images else None)

    def _render_flags(self, camera: str) -> dict[str, bool]:
        """Render as the camera of a carrier- or scene-hidden model would (the sim camera's --hide-carrier,
        --hide-scene)."""
        runner = self.runners.get(camera)
        return runner.settings.render_flags if runner is not None else {}

    def image(self, capture: Capture, camera_index: int = 0) -> np.ndarray:
        return self._frames[capture.seqs[0]][camera_index]

    def reward(self, a: Capture, b: Capture) -> np.ndarray:
        fa, fb = self._frames[a.seqs[0]], self._frames[b.seqs[0]]
        parts, levels, self.last_object_share = [], [], {}
        for i, c in enumerate(self.cameras):
            run = self.runners[c]
            pb = run.prep(fb[i])
            parts.append(run.reward_and_goal_prepped(run.prep(fa[i]), pb))
            levels.append(run.level_gap_from_potential(run.potentials_prepped(pb[None])[0])
                          if run.model.input == "state" else None)
            self.last_object_share[c] = float(run.object_share_prepped(pb[None])[0]) if run.sees_object else None
        gaps = [g for _, g in parts]
        self.last_to_goal = None if any(g is None for g in gaps) else np.concatenate(gaps)
        self.last_level_gap = None if any(g is None for g in levels) else np.concatenate(levels)
        return np.concatenate([r for r, _ in parts])

    def truth(self) -> Truth:
        e = self.world.errors()
        return Truth(pixel_error=e.pixel, error_3d_m=e.metric_m)
