"""Scene: a built model with its kinematic state, task error and snapshots (no physics stepping).
World (physics) and Renderer (pixels) build on it; demonstrations drive its mocap carrier."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict

from .build import ROBOT_PREFIX, build_model
from .cameras import CAMERAS, ERROR_IMAGE_SIZE, metres_per_pixel, project
from .errors import SnapshotMismatch
from .geom import quat_axis_angle, quat_to_mat, rotation_angle_deg
from .spec import SceneSpec
from .tasks import TASKS, TaskDef, sample_start_offset


class Errors(BaseModel):
    """Task error now: pixels in the 580x580 `main` image and metres in 3D (plus orientation)."""

    model_config = ConfigDict(frozen=True)

    pixel: float
    metric_m: float
    object_px: tuple[float, float]
    goal_px: tuple[float, float]
    angle_deg: float  # object frame vs goal frame; part of the task only for 6-DOF tasks


@dataclass(frozen=True)
class BoundTask:
    """A task on a concrete robot: the definition plus the joints it moves."""

    defn: TaskDef
    controlled_joints: tuple[str, ...]

    def __getattr__(self, name: str) -> Any:  # name, dof, colours, ... of the definition
        return getattr(self.defn, name)


def _as_spec(spec: SceneSpec | dict) -> SceneSpec:
    return spec if isinstance(spec, SceneSpec) else SceneSpec.model_validate(spec)


class Scene:
    """A compiled scene and one MjData; kinematics only."""

    def __init__(self, spec: SceneSpec | dict):
        self.spec = _as_spec(spec)
        self.model, self.info = build_model(self.spec)
        self.data = mujoco.MjData(self.model)
        self.task = BoundTask(self.info.task, ())
        if self.info.robot is not None and self.model.nkey:  # robot's home pose, not all joints at 0
            mujoco.mj_resetDataKeyframe(self.model, self.data, 0)
        self._object_ref = self.model.site("object_ref").id
        self._goal = self.model.site("goal").id
        self._kinematics()
        self._goal_pos = self.data.site_xpos[self._goal].copy()
        self._goal_mat = self.data.site_xmat[self._goal].reshape(3, 3).copy()
        self.carrier_geoms = _carrier_geoms(self.model)
        """Geom ids of what carries the object (the robot, or the demonstrator's hand or tool),
        the object itself excluded: the pixels a carrier-hiding render paints over."""
        self.task_geoms = _task_geoms(self.model)
        """Geom ids of the task's object and target (their tape occluders excluded): the only pixels
        a scene-hiding render keeps."""

    def _kinematics(self) -> None:
        # poses of bodies, sites, cameras and lights: all rendering and errors need
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    # ----------------------------------------------------------------- geometry
    @property
    def goal_pos(self) -> np.ndarray:
        return self._goal_pos.copy()

    @property
    def goal_mat(self) -> np.ndarray:
        return self._goal_mat.copy()

    @property
    def object_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._object_ref].copy()

    @property
    def object_mat(self) -> np.ndarray:
        return self.data.site_xmat[self._object_ref].reshape(3, 3).copy()

    def errors(self, camera: str = "main") -> Errors:
        """Error of the current state (call after the state changed: kinematics are up to date
        after World.step/settle/reset and Scene.apply)."""
        return task_errors(self.info.task, self.object_pos, self.object_mat, self._goal_pos, self._goal_mat, camera)

    def metres_per_pixel(self) -> float:
        """Size of a `main` pixel at the goal: 20 px is about this times 20 metres."""
        return metres_per_pixel(CAMERAS["main"], self._goal_pos)

    def workspace_box(self, camera: str = "main", size: int = ERROR_IMAGE_SIZE) -> tuple[int, int, int, int]:
        """Fixed square pixel box (u0, v0, u1, v1) holding every start and goal of this task,
        under every variation; the learner crops to it."""
        return workspace_box(self.spec.task, camera, size)

    # ----------------------------------------------------------------- state
    def snapshot(self) -> dict:
        """Everything a renderer needs to draw this exact state (plain types: msgpack/JSON safe)."""
        return {
            "spec": self.spec.model_dump(mode="json"),
            "time": float(self.data.time),
            "qpos": self.data.qpos.tolist(),
            "mocap_pos": self.data.mocap_pos.tolist(),
            "mocap_quat": self.data.mocap_quat.tolist(),
        }

    def apply(self, snapshot: dict) -> None:
        """Set this scene to a snapshot's state (kinematics only)."""
        try:
            other = SceneSpec.model_validate(snapshot["spec"])
            qpos = np.asarray(snapshot["qpos"], float)
            mpos = np.asarray(snapshot["mocap_pos"], float).reshape(-1, 3)
            mquat = np.asarray(snapshot["mocap_quat"], float).reshape(-1, 4)
        except (KeyError, TypeError, ValueError) as exc:
            raise SnapshotMismatch(f"bad snapshot: {exc}") from exc
        if other != self.spec:
            raise SnapshotMismatch(f"snapshot of {other.model_dump()} given to a scene of {self.spec.model_dump()}")
        if qpos.shape != (self.model.nq,) or mpos.shape[0] != self.model.nmocap or mquat.shape[0] != self.model.nmocap:
            raise SnapshotMismatch(f"snapshot sizes qpos {qpos.shape}, mocap {mpos.shape[0]} do not fit nq "
                                   f"{self.model.nq}, nmocap {self.model.nmocap}")
        if not (np.all(np.isfinite(qpos)) and np.all(np.isfinite(mpos)) and np.all(np.isfinite(mquat))):
            raise SnapshotMismatch("snapshot holds NaN or inf")
        self.data.qpos[:] = qpos
        self.data.mocap_pos[:] = mpos
        self.data.mocap_quat[:] = mquat
        self.data.time = float(snapshot.get("time", 0.0))
        self._kinematics()

    def set_carrier(self, pos: np.ndarray, quat: np.ndarray) -> None:
        """Pose of the demonstrator's carrier (= grasp frame = object body frame); demo scenes only."""
        self.data.mocap_pos[0] = pos
        self.data.mocap_quat[0] = np.asarray(quat) / np.linalg.norm(quat)
        self._kinematics()

    def carrier_pose_for(self, ref_pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """Carrier position that puts the object reference point at `ref_pos` with orientation `quat`."""
        return np.asarray(ref_pos) - quat_to_mat(quat) @ np.asarray(self.info.task.object_ref)


def _carrier_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Geoms of the robot's bodies or the demo's `carrier` body and below, minus the object's subtree
    (the object hangs from the robot's grasp site or the carrier, so walking up from a geom meets
    the object before the carrier)."""
    obj = model.body("object").id

    def carried_by_carrier(body: int) -> bool:
        while body > 0:
            name = model.body(body).name
            if body == obj:
                return False
            if name == "carrier" or name.startswith(ROBOT_PREFIX):
                return True
            body = int(model.body_parentid[body])
        return False

    return np.array([g for g in range(model.ngeom) if carried_by_carrier(int(model.geom_bodyid[g]))], dtype=np.int32)


def _task_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Geoms of the object's and the target's subtrees, minus those named ``*_occluder`` (the tape of
    the occlusion variations, which object-centred input drops as well: it is not the object's colour)."""
    roots = {model.body("object").id, model.body("target").id}

    def in_task(body: int) -> bool:
        while body > 0:
            if body in roots:
                return True
            body = int(model.body_parentid[body])
        return False

    return np.array([g for g in range(model.ngeom) if in_task(int(model.geom_bodyid[g]))
                     and not (model.geom(g).name or "").endswith("_occluder")], dtype=np.int32)


def task_errors(task: TaskDef, obj_pos, obj_mat, goal_pos, goal_mat, camera: str = "main") -> Errors:
    cam = CAMERAS[camera]
    px = project(cam, np.stack([obj_pos, goal_pos]))
    angle = rotation_angle_deg(obj_mat, goal_mat)
    if task.yaw_symmetric:
        flipped = goal_mat @ quat_to_mat(quat_axis_angle([0, 0, 1], np.pi))
        angle = min(angle, rotation_angle_deg(obj_mat, flipped))
    return Errors(pixel=float(np.linalg.norm(px[0] - px[1])), metric_m=float(np.linalg.norm(obj_pos - goal_pos)),
                  object_px=(float(px[0, 0]), float(px[0, 1])), goal_px=(float(px[1, 0]), float(px[1, 1])),
                  angle_deg=angle)


@lru_cache(maxsize=64)
def task_colours(task: str) -> tuple[tuple[float, float, float], ...]:
    """RGB (0..1) of every part of a task's object and target (the geoms a scene-hiding render keeps):
    plug_in's plug has gray prongs beside its yellow body, screw_driver's handle a gray shaft."""
    model, _ = build_model(SceneSpec(task=task, carrier="hand"))
    return tuple(dict.fromkeys(tuple(round(float(c), 4) for c in model.geom_rgba[g][:3]) for g in _task_geoms(model)))


@lru_cache(maxsize=64)
def goal_positions(task: str) -> tuple[tuple[float, float, float], ...]:
    """Goal positions of a task without variation and under each target-moving variation."""
    out = []
    for var in (None, "change_target1", "change_target2"):
        model, _ = build_model(SceneSpec(task=task, variation=var, carrier="hand"))
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        out.append(tuple(float(v) for v in data.site("goal").xpos))
    return tuple(out)


@lru_cache(maxsize=64)
def workspace_box(task: str, camera: str = "main", size: int = ERROR_IMAGE_SIZE, margin_px: int = 24
                  ) -> tuple[int, int, int, int]:
    """Square pixel box containing the start region (densely sampled) and every goal variant, plus a
    margin; starts are drawn around the task's nominal goal under every variation, so one box fits all."""
    t = TASKS[task]
    goals = np.asarray(goal_positions(task))
    rng = np.random.default_rng(0)
    starts = goals[0] + np.array([sample_start_offset(t, rng) for _ in range(3000)])
    px = project(CAMERAS[camera], np.concatenate([starts, goals]), size, size)
    m = margin_px * size / ERROR_IMAGE_SIZE
    u0, v0 = np.nanmin(px, axis=0) - m
    u1, v1 = np.nanmax(px, axis=0) + m
    side = min(max(u1 - u0, v1 - v0), size)
    cu, cv = (u0 + u1) / 2, (v0 + v1) / 2
    u0 = int(round(np.clip(cu - side / 2, 0, size - side)))
    v0 = int(round(np.clip(cv - side / 2, 0, size - side)))
    return u0, v0, int(u0 + round(side)), int(v0 + round(side))
