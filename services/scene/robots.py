"""Robot MJCF files and the robot convention (services/robot_sim/robots/README.md)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from .errors import RobotConventionError

ROBOT_DIR = Path(__file__).resolve().parents[1] / "robot_sim" / "robots"
ROBOTS: dict[str, Path] = {"arm6": ROBOT_DIR / "arm6.xml", "gantry3": ROBOT_DIR / "gantry3.xml"}


@dataclass(frozen=True)
class RobotInfo:
    """What the convention guarantees about a robot, read from its compiled model."""

    name: str
    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]  # "hinge" or "slide"
    lower: np.ndarray
    upper: np.ndarray
    home: np.ndarray  # keyframe "home" if present, else the middle of every range

    @property
    def dof(self) -> int:
        return len(self.joint_names)


def robot_path(robot: str) -> Path:
    """The MJCF file of a robot given by name or path."""
    return ROBOTS[robot] if robot in ROBOTS else Path(robot)


def load_robot_spec(robot: str) -> mujoco.MjSpec:
    """A fresh MjSpec of the robot (attaching moves bodies out of a spec, so never reuse one)."""
    return mujoco.MjSpec.from_file(str(robot_path(robot)))


def check_robot(robot: str) -> RobotInfo:
    """Compile the robot alone and check the convention; raise RobotConventionError naming what is wrong."""
    path = robot_path(robot)
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except Exception as exc:  # mujoco raises ValueError with the parser message
        raise RobotConventionError(f"{path}: does not compile: {exc}") from exc
    names = [model.joint(i).name for i in range(model.njnt)]
    n = len(names)
    expected = [f"j{k}" for k in range(1, n + 1)]
    if n == 0 or names != expected:
        raise RobotConventionError(f"{path}: joints must be named j1..jn in tree order, found {names}")
    types = []
    for i in range(n):
        jt = int(model.jnt_type[i])
        if jt not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
            raise RobotConventionError(f"{path}: joint {names[i]} must be hinge or slide")
        if not model.jnt_limited[i]:
            raise RobotConventionError(f"{path}: joint {names[i]} needs a range (limited)")
        types.append("hinge" if jt == int(mujoco.mjtJoint.mjJNT_HINGE) else "slide")
    if model.nu != n:
        raise RobotConventionError(f"{path}: needs one position actuator per joint, found {model.nu} for {n} joints")
    for i, jn in enumerate(names):
        act = model.actuator(jn) if jn in [model.actuator(a).name for a in range(model.nu)] else None
        if act is None:
            raise RobotConventionError(f"{path}: no actuator named {jn}")
        if int(model.actuator_trntype[act.id]) != int(mujoco.mjtTrn.mjTRN_JOINT) or model.actuator_trnid[act.id, 0] != i:
            raise RobotConventionError(f"{path}: actuator {jn} must drive joint {jn}")
        kp = model.actuator_gainprm[act.id, 0]
        if not (kp > 0 and np.isclose(model.actuator_biasprm[act.id, 1], -kp)):
            raise RobotConventionError(f"{path}: actuator {jn} must be a <position> actuator (kp > 0)")
    body_names = [model.body(i).name for i in range(model.nbody)]
    if "gripper" not in body_names:
        raise RobotConventionError(f"{path}: needs a body named 'gripper'")
    gripper = model.body("gripper").id
    for site in ("ee", "grasp"):
        if site not in [model.site(i).name for i in range(model.nsite)]:
            raise RobotConventionError(f"{path}: needs a site named {site!r}")
        b = model.site_bodyid[model.site(site).id]
        while b not in (gripper, 0):
            b = model.body_parentid[b]
        if b != gripper:
            raise RobotConventionError(f"{path}: site {site!r} must be inside body 'gripper'")
    lower, upper = model.jnt_range[:, 0].copy(), model.jnt_range[:, 1].copy()
    keys = [model.key(i).name for i in range(model.nkey)]
    home = model.key("home").qpos[:n].copy() if "home" in keys else (lower + upper) / 2.0
    name = robot if robot in ROBOTS else path.stem
    return RobotInfo(name, tuple(names), tuple(types), lower, upper, np.clip(home, lower, upper))
