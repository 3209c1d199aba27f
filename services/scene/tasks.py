"""The paper's four tasks as data plus the geometry of their object and target.

Frames: the scene origin is the workspace centre on the table top (z up, `main` camera on -y).
The held object's body frame is the robot's `grasp` site frame (z pointing from the fingertips
back to the palm, x across the fingers), so objects are modelled upright around the grasp point.
Site `object_ref` is the point whose distance to site `goal` (on the target) is the task error."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from schemas.tasks import TASKS as CATALOGUE

from .errors import UnsupportedTask
from .geom import add, quat_axis_angle, quat_mul
from .robots import RobotInfo

RGB = tuple[float, float, float]
BLOCK_HALF_DEFAULT = 0.015
OCCLUDER_RGB: RGB = (0.07, 0.07, 0.08)  # black tape
TAPE_RGB: RGB = (0.86, 0.82, 0.70)  # masking tape


@dataclass(frozen=True)
class TaskDef:
    """A task: its DOF, colours, target placement, start region and geometry builders."""

    name: str
    dof: int
    description: str
    object_rgb: RGB
    target_rgb: RGB
    object_ref: tuple[float, float, float]  # in the object (grasp) frame
    target_xy: tuple[float, float] = (0.0, 0.0)
    target_z: float = 0.0  # height of the target body origin above the table
    target_tilt_deg: float = 0.0  # about x: the target face turns toward the main camera
    target_yaw_deg: float = 0.0
    # starts: offsets from the nominal goal (the same under every variation) inside this box and
    # distance range, and at least min_start_px from the actual goal in `main`
    start_lo: tuple[float, float, float] = (-0.13, -0.09, 0.03)
    start_hi: tuple[float, float, float] = (0.13, 0.09, 0.12)
    start_dist: tuple[float, float] = (0.08, 0.17)
    start_tilt_deg: tuple[float, float] = (0.0, 0.0)  # start orientation offset (6-DOF tasks)
    min_start_px: float = 50.0  # a start must be at least this far from the goal in `main`
    yaw_symmetric: bool = False  # object and goal look the same turned 180 deg about z
    grip_top: float = BLOCK_HALF_DEFAULT  # top of the held part above the grasp point (where a hand pinches)
    grip_half_x: float = BLOCK_HALF_DEFAULT  # half width of the held part across the fingers
    build_object: Callable = field(default=None, repr=False)  # (body, occluded) -> None
    build_target: Callable = field(default=None, repr=False)  # (target_body, occluded) -> None (adds site goal)
    build_board: Callable | None = field(default=None, repr=False)  # (spec, worldbody) -> None

    def target_pose(self, shift_xy=(0.0, 0.0), extra_yaw_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """World position and quaternion of the target body."""
        pos = np.array([self.target_xy[0] + shift_xy[0], self.target_xy[1] + shift_xy[1], self.target_z])
        yaw = quat_axis_angle([0, 0, 1], np.radians(self.target_yaw_deg + extra_yaw_deg))
        tilt = quat_axis_angle([1, 0, 0], np.radians(self.target_tilt_deg))
        return pos, quat_mul(yaw, tilt)


def controlled_joints(task: TaskDef, robot: RobotInfo) -> tuple[str, ...]:
    """Joints the task moves on this robot: 3-DOF tasks use j1..j3 (the rest hold their pose),
    6-DOF tasks use all joints and need at least six."""
    n = robot.dof
    if n < task.dof:
        raise UnsupportedTask(f"task {task.name} needs {task.dof} task DOF; robot {robot.name} has {n} joints")
    return robot.joint_names[: task.dof] if task.dof == 3 else robot.joint_names


# ---------------------------------------------------------------- stack_blocks
BLOCK_HALF = 0.015
TARGET_BLOCK_HALF = (0.035, 0.035, 0.025)


def _block_object(body, occluded: bool) -> None:
    add(body, "box", [BLOCK_HALF] * 3, rgba=(0.85, 0.12, 0.10), name="object_block")
    if occluded:
        add(body, "box", [BLOCK_HALF + 0.001, 0.0008, BLOCK_HALF + 0.001], pos=(0, -BLOCK_HALF - 0.0008, 0),
            rgba=OCCLUDER_RGB, name="object_occluder")


def _block_target(body, occluded: bool) -> None:
    hx, hy, hz = TARGET_BLOCK_HALF
    add(body, "box", [hx, hy, hz], pos=(0, 0, hz), rgba=(0.12, 0.32, 0.85), name="target_block")
    if occluded:
        add(body, "box", [hx + 0.001, 0.001, hz + 0.001], pos=(0, -hy - 0.001, hz), rgba=OCCLUDER_RGB,
            name="target_occluder")
    body.add_site(name="goal", pos=[0, 0, 2 * hz + BLOCK_HALF], size=[0.003, 0, 0], rgba=[0, 1, 0, 0])


# ---------------------------------------------------------------- plug_in
PLUG_HALF = (0.015, 0.011, 0.012)
SOCKET_HALF = (0.022, 0.016, 0.012)
BOARD_TOP = 0.006


def _plug_object(body, occluded: bool) -> None:
    hx, hy, hz = PLUG_HALF
    add(body, "box", [hx, hy, hz], rgba=(0.95, 0.72, 0.08), name="object_plug")
    for x in (-0.006, 0.006):  # prongs: hidden in the socket once plugged in
        add(body, "box", [0.0012, 0.004, 0.007], pos=(x, 0, -hz - 0.007), rgba=(0.78, 0.76, 0.70))
    add(body, "capsule", [0.004], fromto=(0, hy, 0.004, 0, hy + 0.05, 0.02), rgba=(0.12, 0.12, 0.12))  # cable
    if occluded:
        add(body, "box", [hx + 0.001, 0.0008, hz + 0.001], pos=(0, -hy - 0.0008, 0), rgba=OCCLUDER_RGB,
            name="object_occluder")


def _socket_target(body, occluded: bool) -> None:
    hx, hy, hz = SOCKET_HALF
    add(body, "box", [hx, hy, hz], pos=(0, 0, hz), rgba=(0.93, 0.93, 0.90), name="target_socket")
    for x in (-0.006, 0.006):
        add(body, "box", [0.0016, 0.0045, 0.0004], pos=(x, 0, 2 * hz), rgba=(0.05, 0.05, 0.05))
    if occluded:
        add(body, "box", [hx + 0.001, 0.001, hz + 0.001], pos=(0, -hy - 0.001, hz), rgba=OCCLUDER_RGB,
            name="target_occluder")
    body.add_site(name="goal", pos=[0, 0, 2 * hz], size=[0.003, 0, 0], rgba=[0, 1, 0, 0])


def _tilted_socket_target(body, occluded: bool) -> None:
    add(body, "box", [0.034, 0.030, 0.045], pos=(0, 0, -0.045), rgba=(0.45, 0.47, 0.50), name="target_mount")
    _socket_target(body, occluded)


def _pcb_board(spec, world) -> None:
    add(world, "box", [0.21, 0.16, BOARD_TOP / 2], pos=(0, 0, BOARD_TOP / 2), material="pcb", name="board")


# ---------------------------------------------------------------- screw_driver
SHAFT_END = -0.135


def _screwdriver_object(body, occluded: bool) -> None:
    add(body, "cylinder", [0.012, 0.035], pos=(0, 0, -0.005), rgba=(0.85, 0.22, 0.06), name="object_handle")
    add(body, "cylinder", [0.0125, 0.004], pos=(0, 0, -0.043), rgba=(0.15, 0.15, 0.15))
    add(body, "cylinder", [0.0022, 0.043], pos=(0, 0, -0.090), rgba=(0.75, 0.76, 0.80), name="object_shaft")
    add(body, "capsule", [0.0014], fromto=(0, 0, -0.128, 0, 0, SHAFT_END + 0.0014), rgba=(0.30, 0.30, 0.32),
        name="object_tip")
    if occluded:
        add(body, "box", [0.0135, 0.001, 0.022], pos=(0, -0.0125, -0.005), rgba=OCCLUDER_RGB, name="object_occluder")


def _mark_target(body, occluded: bool) -> None:
    add(body, "cylinder", [0.009, 0.0002], pos=(0, 0, 0.0002), rgba=(0.55, 0.65, 0.95))
    add(body, "cylinder", [0.0045, 0.0003], pos=(0, 0, 0.0004), rgba=(0.10, 0.15, 0.70), name="target_mark")
    if occluded:
        add(body, "box", [0.014, 0.0045, 0.0003], pos=(0, -0.0045, 0.0009), rgba=TAPE_RGB, name="target_occluder")
    body.add_site(name="goal", pos=[0, 0, 0.0007], size=[0.002, 0, 0], rgba=[0, 1, 0, 0])


def _paper_board(spec, world) -> None:
    add(world, "box", [0.15, 0.11, 0.0015], pos=(0, 0, 0.0015), material="paper", name="board")


def _task(name: str, **geometry) -> TaskDef:
    """The catalogue's entry (schemas.tasks: name, DOF, description, colours) with its geometry."""
    t = CATALOGUE[name]
    return TaskDef(t.name, t.dof, t.description, object_rgb=t.object_rgb, target_rgb=t.target_rgb, **geometry)


TASKS: dict[str, TaskDef] = {
    "stack_blocks": _task("stack_blocks", object_ref=(0.0, 0.0, 0.0), build_object=_block_object,
                          build_target=_block_target),
    "plug_in": _task(
        "plug_in", object_ref=(0.0, 0.0, -PLUG_HALF[2]), target_z=BOARD_TOP, yaw_symmetric=True, grip_top=PLUG_HALF[2],
        build_object=_plug_object, build_target=_socket_target, build_board=_pcb_board),
    "plug_in_6dof": _task(
        "plug_in_6dof", object_ref=(0.0, 0.0, -PLUG_HALF[2]),
        target_z=0.045, target_tilt_deg=30.0, target_yaw_deg=25.0, yaw_symmetric=True,
        start_lo=(-0.12, -0.12, 0.04), start_hi=(0.12, 0.05, 0.12), start_tilt_deg=(12.0, 30.0),
        grip_top=PLUG_HALF[2],
        build_object=_plug_object, build_target=_tilted_socket_target, build_board=_pcb_board),
    "screw_driver": _task(
        "screw_driver", object_ref=(0.0, 0.0, SHAFT_END), target_z=0.003, grip_top=0.03, grip_half_x=0.012,
        build_object=_screwdriver_object, build_target=_mark_target, build_board=_paper_board),
}
assert set(TASKS) == set(CATALOGUE), "every catalogue task has its geometry here"


def sample_start_offset(task: TaskDef, rng: np.random.Generator) -> np.ndarray:
    """A start offset from the goal inside the task's box and distance range (rejection sampling)."""
    lo, hi = np.asarray(task.start_lo), np.asarray(task.start_hi)
    for _ in range(10_000):
        off = rng.uniform(lo, hi)
        if task.start_dist[0] <= np.linalg.norm(off) <= task.start_dist[1]:
            return off
    raise RuntimeError(f"task {task.name}: start box and distance range do not intersect")


def sample_start_rotation(task: TaskDef, rng: np.random.Generator) -> np.ndarray:
    """Quaternion offset of the start orientation from the goal's (identity for 3-DOF tasks)."""
    lo, hi = task.start_tilt_deg
    if hi <= 0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = rng.normal(size=3)
    return quat_axis_angle(axis, np.radians(rng.uniform(lo, hi)))
