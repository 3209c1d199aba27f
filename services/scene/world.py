"""World: the robot in its task scene, with joint position control and physics.

Control is by MuJoCo position actuators (one per joint, the robot convention) on a gravity-
compensated arm: a command is a joint target, physics moves the joints there with realistic
dynamics, and settle() reports how long that took in simulated time. Kinematic setting would
teleport the arm; servos give the controller a settle time and small overshoot like a real arm."""

from __future__ import annotations

import mujoco
import numpy as np

from .build import ROBOT_PREFIX
from .errors import IKError, InvalidCommand, NoRobot, UnsupportedTask
from .geom import mat_to_quat, quat_axis_angle, quat_mul, quat_to_mat
from .ik import solve_ik as _solve_ik
from .scene import BoundTask, Scene
from .spec import SceneSpec
from .tasks import controlled_joints, sample_start_offset, sample_start_rotation


def _as_slice(index: np.ndarray) -> slice | np.ndarray:
    """The same selection as a slice where `index` counts up one by one (a slice is cheaper to index by), else itself."""
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index


class World(Scene):
    """Robot + task scene with physics. Build one per process; not thread-safe."""

    def __init__(self, spec: SceneSpec | dict):
        super().__init__(spec)
        robot = self.info.robot
        if robot is None:
            raise NoRobot(f"scene carrier is {self.spec.carrier!r}; World needs carrier='robot'")
        self.robot = robot
        self.joint_names: tuple[str, ...] = robot.joint_names
        self.lower = robot.lower.copy()
        self.upper = robot.upper.copy()
        self.dof = robot.dof
        m = self.model
        jids = [m.joint(ROBOT_PREFIX + j).id for j in self.joint_names]
        self._qadr = np.array([m.jnt_qposadr[j] for j in jids])
        self._dadr = np.array([m.jnt_dofadr[j] for j in jids])
        self._act = np.array([m.actuator(ROBOT_PREFIX + j).id for j in self.joint_names])
        self.task = BoundTask(self.info.task, controlled_joints(self.info.task, robot))
        self.controlled_index = np.array([self.joint_names.index(j) for j in self.task.controlled_joints])
        self._scratch = mujoco.MjData(m)
        self._goal_q = self._solve_goal_pose()
        self.reset(self.spec.seed)

    # ----------------------------------------------------------------- state
    @property
    def q(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    @property
    def qd(self) -> np.ndarray:
        return self.data.qvel[self._dadr].copy()

    @property
    def target(self) -> np.ndarray:
        return self.data.ctrl[self._act].copy()

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def goal_q(self) -> np.ndarray:
        """A joint configuration that puts the object exactly at the goal (uncontrolled joints
        hold these values for the whole task)."""
        return self._goal_q.copy()

    def info_dict(self) -> dict:
        """What a robot reports about itself (DOF, joints, limits, model)."""
        return {"model": self.robot.name, "dof": self.dof, "joint_names": list(self.joint_names),
                "joint_types": list(self.robot.joint_types), "lower": self.lower.tolist(),
                "upper": self.upper.tolist(), "controlled_joints": list(self.task.controlled_joints),
                "task": self.spec.task, "task_dof": self.task.dof}

    # ----------------------------------------------------------------- control
    def clamp(self, q, max_step: float | None = None, reference: np.ndarray | None = None) -> np.ndarray:
        """Validate a joint target and clamp it to the limits and, if given, to `max_step` per
        joint from `reference` (default: the current target). Raises InvalidCommand."""
        arr = np.asarray(q, dtype=float)
        if arr.shape != (self.dof,):
            raise InvalidCommand(f"joint target has shape {arr.shape}; this robot needs ({self.dof},)")
        if not np.all(np.isfinite(arr)):
            raise InvalidCommand(f"joint target {arr.tolist()} holds NaN or inf")
        if max_step is not None:
            ref = self.target if reference is None else np.asarray(reference, float)
            arr = ref + np.clip(arr - ref, -max_step, max_step)
        return np.clip(arr, self.lower, self.upper)

    def set_target(self, q) -> np.ndarray:
        """Command a joint target (validated and clamped to limits); returns what was applied."""
        applied = self.clamp(q)
        self.data.ctrl[self._act] = applied
        return applied

    def step(self, n: int = 1) -> None:
        """Advance physics by n steps of TIMESTEP seconds."""
        for _ in range(int(n)):
            mujoco.mj_step(self.model, self.data)

    def settle(self, max_time: float = 2.0, tol: float = 2e-4, vel_tol: float = 5e-3) -> float:
        """Step until every joint is within `tol` of its target and slower than `vel_tol`, or
        `max_time` simulated seconds passed; returns the simulated seconds it took."""
        m, d = self.model, self.data
        t0 = d.time
        until = max_time - 0.5 * m.opt.timestep
        # the arrays once, outside the loop: the check runs every physics step, and the property
        # copies and np.max's dispatch cost more than the step itself (same comparisons, same values)
        qpos, qvel, qadr, dadr = d.qpos, d.qvel, _as_slice(self._qadr), _as_slice(self._dadr)
        target = self.target  # the targets hold while the joints settle
        while d.time - t0 < until:
            if np.abs(qpos[qadr] - target).max() < tol and np.abs(qvel[dadr]).max() < vel_tol:
                break
            mujoco.mj_step(m, d)
        self._kinematics()
        return float(self.data.time - t0)

    def teleport(self, q) -> None:
        """Put the joints at q at rest with the target there too (resets, tests, ideal trajectories)."""
        applied = self.clamp(q)
        self.data.qpos[self._qadr] = applied
        self.data.qvel[:] = 0.0
        self.data.ctrl[self._act] = applied
        mujoco.mj_forward(self.model, self.data)

    # ----------------------------------------------------------------- IK and starts
    def solve_ik(self, target_pos, joints: tuple[str, ...] | None = None, target_quat=None,
                 q0: np.ndarray | None = None, tol_m: float = 1e-4) -> np.ndarray:
        """Joint vector (all joints) putting the object reference point at `target_pos` (and the
        object frame at `target_quat`, w x y z), moving only `joints` (default: the task's).
        Joints not moved keep their values from `q0` (default: current); the search starts at `q0`
        and, failing that, at the goal pose. Raises IKError."""
        joints = self.task.controlled_joints if joints is None else tuple(joints)
        idx = np.array([self.joint_names.index(j) for j in joints])
        base = self.q if q0 is None else np.asarray(q0, float)
        self._scratch.qpos[:] = self.data.qpos
        self._scratch.qpos[self._qadr] = base
        mat = None if target_quat is None else quat_to_mat(target_quat)
        args = (self.model, self._scratch, self._object_ref, self._qadr[idx], self._dadr[idx], self.lower[idx],
                self.upper[idx], np.asarray(target_pos, float), mat)
        try:
            sol, _, _ = _solve_ik(*args, base[idx], tol_m=tol_m)
        except IKError:
            seed = getattr(self, "_goal_q", self.robot.home)
            if np.allclose(seed[idx], base[idx]):
                raise
            sol, _, _ = _solve_ik(*args, seed[idx], tol_m=tol_m)  # from far away: retry from the goal pose
        out = base.copy()
        out[idx] = sol
        return out

    def _solve_goal_pose(self) -> np.ndarray:
        # 3-DOF tasks: object upright (gripper down); 6-DOF: the goal frame, or for objects that
        # look the same turned 180 deg, whichever of the two frames is closer to the home pose
        goals = [None]
        if self.task.dof == 6:
            goals = [self._goal_mat]
            if self.task.yaw_symmetric:
                goals.append(self._goal_mat @ quat_to_mat(quat_axis_angle([0, 0, 1], np.pi)))
        elif self.dof > 3:
            goals = [np.eye(3)]
        best, err = None, None
        for mat in goals:
            quat = None if mat is None else mat_to_quat(mat)
            try:
                q = self.solve_ik(self._goal_pos, self.joint_names, quat, q0=self.robot.home)
            except IKError as exc:
                err = exc
                continue
            if best is None or np.linalg.norm(q - self.robot.home) < np.linalg.norm(best[0] - self.robot.home):
                best = (q, mat)
        if best is None:
            raise UnsupportedTask(f"robot {self.robot.name} cannot reach the goal of {self.spec.task}: {err}")
        self._goal_frame = best[1] if best[1] is not None else self._goal_mat
        return best[0]

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Random start (seeded; default the spec's seed): object in the gripper 8-17 cm from the
        goal, at rest. Returns the start joint vector."""
        rng = np.random.default_rng(self.spec.seed if seed is None else seed)
        nominal_goal = np.asarray(_nominal_goal(self.spec.task))
        defn = self.task.defn
        for _ in range(200):
            pos = nominal_goal + sample_start_offset(defn, rng)
            quat = None
            if defn.dof == 6:
                quat = quat_mul(sample_start_rotation(defn, rng), mat_to_quat(self._goal_frame))
            try:
                q = self.solve_ik(pos, self.task.controlled_joints, quat, q0=self._goal_q, tol_m=5e-4)
            except IKError:
                continue
            self.teleport(q)
            err = self.errors()
            u, v = err.object_px
            if err.pixel >= defn.min_start_px and 0 <= u < 580 and 0 <= v < 580:
                self.data.time = 0.0
                return q
        raise UnsupportedTask(f"no reachable start found for {self.spec.task} on {self.robot.name}")


def _nominal_goal(task: str) -> tuple[float, float, float]:
    from .scene import goal_positions

    return goal_positions(task)[0]
