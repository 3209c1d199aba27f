"""Build the MuJoCo model of a SceneSpec with MjSpec: table, task board, target, robot (or a
demonstrator's carrier), held object, variation extras, lights and the two cameras.

Everything is a pure function of the spec (textures use fixed seeds), so two processes that
build the same spec get identical models."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from . import textures
from .cameras import CAMERAS
from .carriers import build_gripper_tool, build_hand
from .geom import add
from .robots import RobotInfo, check_robot, load_robot_spec
from .spec import HandLook, SceneSpec
from .tasks import TASKS, TaskDef
from .variations import NO_VARIATION, VARIATIONS, VariationDef

ROBOT_PREFIX = "robot/"
TIMESTEP = 0.002
OFFSCREEN = 1280  # largest render size


@dataclass(frozen=True)
class BuildInfo:
    """What the builder decided, for the code that runs the model."""

    task: TaskDef
    variation: VariationDef
    robot: RobotInfo | None  # None in demonstration scenes (the robot is removed)
    target_pos: np.ndarray
    target_quat: np.ndarray


def _texture(spec: mujoco.MjSpec, name: str, img: np.ndarray, repeat=(1.0, 1.0)) -> None:
    h, w, _ = img.shape
    tex = spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, width=w, height=h, nchannel=3)
    # MuJoCo's 2D texture rows run bottom-up relative to image rows
    tex.data = np.ascontiguousarray(img[::-1]).tobytes()
    mat = spec.add_material(name=name, texrepeat=list(repeat), texuniform=False)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = name


def _clutter(world, rng: np.random.Generator, n: int, keep_out: tuple[float, float]) -> None:
    """Random coloured objects on the table, outside the workspace footprint `keep_out` (half x, y)."""
    placed = 0
    while placed < n:
        x, y = rng.uniform([-0.32, -0.22], [0.28, 0.34])
        if abs(x) < keep_out[0] and abs(y) < keep_out[1]:
            continue
        rgb = tuple(float(c) for c in rng.uniform(0.05, 1.0, 3))
        h = float(rng.uniform(0.01, 0.05))
        kind = ["box", "cylinder", "sphere"][placed % 3]
        size = [float(rng.uniform(0.012, 0.035)), float(rng.uniform(0.012, 0.035)), h][: {"box": 3, "cylinder": 2, "sphere": 1}[kind]]
        if kind == "cylinder":
            size = [size[0], h]
        z = size[0] if kind == "sphere" else h
        quat = [np.cos(a := float(rng.uniform(0, np.pi))), 0, 0, np.sin(a)]
        add(world, kind, size, pos=(x, y, z), rgba=rgb, quat=quat, name=f"clutter{placed}")
        placed += 1


def _mug(world, pos) -> None:
    x, y = pos
    add(world, "cylinder", [0.036, 0.045], pos=(x, y, 0.045), rgba=(0.15, 0.62, 0.30), name="extra_mug")
    add(world, "cylinder", [0.031, 0.001], pos=(x, y, 0.0905), rgba=(0.25, 0.14, 0.08), name="extra_mug_coffee")
    add(world, "capsule", [0.007], fromto=(x + 0.036, y, 0.07, x + 0.058, y, 0.045), rgba=(0.15, 0.62, 0.30))
    add(world, "capsule", [0.007], fromto=(x + 0.058, y, 0.045, x + 0.036, y, 0.02), rgba=(0.15, 0.62, 0.30))


def build_spec(spec: SceneSpec) -> tuple[mujoco.MjSpec, BuildInfo]:
    """The MjSpec of a scene (not compiled) and what was decided while building it."""
    task = TASKS[spec.task]
    var = VARIATIONS[spec.variation] if spec.variation else NO_VARIATION
    s = mujoco.MjSpec()
    s.modelname = f"{spec.task}-{spec.variation or 'none'}"
    s.compiler.degree = False
    s.option.timestep = TIMESTEP
    s.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # no grasp or contact physics: the object is rigidly held and the task is visual; contacts
    # would make settling depend on collisions the paper's tasks never relied on
    s.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    s.visual.global_.offwidth = OFFSCREEN
    s.visual.global_.offheight = OFFSCREEN
    s.visual.quality.shadowsize = 1024
    # no multisampling: a pixel is one sample, so a flat-coloured pass tells a hidden element's pixels
    # exactly (services.scene.render), and software OpenGL renders a frame in about half the time
    s.visual.quality.offsamples = 0
    s.visual.headlight.ambient = [0.28, 0.28, 0.28]
    s.visual.headlight.diffuse = [0.35, 0.35, 0.35]
    s.visual.headlight.specular = [0.05, 0.05, 0.05]
    s.visual.map.znear = 0.02

    _texture(s, "table", textures.table(), repeat=(1, 1))
    _texture(s, "messy", textures.messy(), repeat=(1, 1))
    _texture(s, "pcb", textures.circuit_board(), repeat=(1, 1))
    _texture(s, "paper", textures.paper(), repeat=(1, 1))
    w = s.worldbody
    add(w, "box", [0.8, 0.6, 0.02], pos=(0, 0.1, -0.02), material="messy" if var.messy_background else "table",
        name="table")
    add(w, "box", [3, 3, 0.01], pos=(0, 0, -0.76), rgba=(0.38, 0.38, 0.40), name="floor")
    add(w, "box", [3, 0.01, 1.5], pos=(0, 1.6, 0.4), rgba=(0.62, 0.64, 0.66), name="wall_back")
    add(w, "box", [0.01, 3, 1.5], pos=(-1.6, 0, 0.4), rgba=(0.60, 0.62, 0.60), name="wall_left")
    w.add_light(name="key", pos=[-0.35, -0.45, 1.3], dir=[0.27, 0.35, -1.0], diffuse=[0.62, 0.62, 0.60],
                specular=[0.15, 0.15, 0.15], castshadow=True, cutoff=60, exponent=1)
    if var.extra_light:
        # from behind the scene, facing the camera: brightens and tints every upward face, glints
        w.add_light(name="opposite", pos=[0.0, 0.6, 0.8], dir=[0.0, -0.6, -0.75], diffuse=[1.0, 0.9, 0.7],
                    specular=[0.6, 0.6, 0.5], castshadow=False, cutoff=75, exponent=1)
    for cam in CAMERAS.values():
        w.add_camera(name=cam.name, pos=list(cam.pos), xyaxes=cam.xyaxes(), fovy=cam.fovy_deg)

    if task.build_board is not None:
        task.build_board(s, w)
    if var.messy_background:
        _clutter(w, np.random.default_rng(5), 10, keep_out=(0.2, 0.17))
    if var.extra_object:
        _mug(w, (-0.2, 0.09))

    tpos, tquat = task.target_pose(var.target_shift_xy(), var.target_yaw_deg)
    target = w.add_body(name="target", pos=tpos.tolist(), quat=tquat.tolist())
    task.build_target(target, var.target_occluded)

    robot_info = None
    if spec.carrier == "robot":
        robot_info = check_robot(spec.robot)
        rspec = load_robot_spec(spec.robot)
        frame = w.add_frame()
        frame.attach_body(rspec.worldbody.first_body(), ROBOT_PREFIX, "")
        grasp = s.site(ROBOT_PREFIX + "grasp")
        holder = grasp.parent.add_body(name="object", pos=list(grasp.pos), quat=list(grasp.quat))
        # an ideal gravity-compensated arm: position servos hold targets without droop
        for body in s.bodies:
            if body.name != "world":
                body.gravcomp = 1.0
    else:
        holder_parent = w.add_body(name="carrier", mocap=True, pos=[0, 0, 0.3])
        look = spec.hand or HandLook()
        if spec.carrier == "hand":
            build_hand(holder_parent, look, task.grip_top, task.grip_half_x)
        else:
            build_gripper_tool(holder_parent, spec.robot, look)
        holder = holder_parent.add_body(name="object")
        for key in list(s.keys):  # an attached gripper brings the robot's keyframes along
            s.delete(key)
    task.build_object(holder, var.object_occluded)
    holder.add_site(name="object_ref", pos=list(task.object_ref), size=[0.003, 0, 0], rgba=[1, 0, 1, 0])
    return s, BuildInfo(task, var, robot_info, tpos, tquat)


def build_model(spec: SceneSpec) -> tuple[mujoco.MjModel, BuildInfo]:
    """Compile the scene of `spec`."""
    s, info = build_spec(spec)
    return s.compile(), info
