"""Every Zenoh key of eyehand is spelled here and nowhere else.

Namespace: ``eyehand/<rig>/...``. A rig is one robot cell (robot, cameras, controller);
several rigs can share one reward service.
"""

import re

ROOT = "eyehand"
_NAME = re.compile(r"^[A-Za-z0-9_\-.]{1,64}$")


def check_name(kind: str, value: str) -> str:
    """Names go inside keys, so they may not contain '/', '*', '$', '?' or '#'."""
    if not _NAME.match(value):
        raise ValueError(f"{kind} name {value!r} is invalid: use 1-64 characters of A-Z a-z 0-9 _ - .")
    return value


def rig_root(rig: str) -> str:
    return f"{ROOT}/{check_name('rig', rig)}"


def camera_frame(rig: str, camera: str) -> str:
    return f"{rig_root(rig)}/camera/{check_name('camera', camera)}/frame"


def camera_frames(rig: str) -> str:
    return f"{rig_root(rig)}/camera/*/frame"


def robot_state(rig: str, robot: str) -> str:
    return f"{rig_root(rig)}/robot/{check_name('robot', robot)}/state"


def robot_command(rig: str, robot: str) -> str:
    return f"{rig_root(rig)}/robot/{check_name('robot', robot)}/command"


def robot_commands(rig: str) -> str:
    return f"{rig_root(rig)}/robot/*/command"


def robot_info(rig: str, robot: str) -> str:
    return f"{rig_root(rig)}/robot/{check_name('robot', robot)}/info"


def robot_reset(rig: str, robot: str) -> str:
    """Queryable of simulated robots: SimReset -> JointState (evaluation)."""
    return f"{rig_root(rig)}/robot/{check_name('robot', robot)}/reset"


def world_state(rig: str) -> str:
    return f"{rig_root(rig)}/world/state"


def reward_vector(rig: str) -> str:
    return f"{rig_root(rig)}/reward/vector"


def reward_pair(rig: str) -> str:
    return f"{rig_root(rig)}/reward/pair"


def controller_status(rig: str) -> str:
    return f"{rig_root(rig)}/controller/status"


def controller_goal(rig: str) -> str:
    return f"{rig_root(rig)}/controller/goal"


def alive(rig: str, service: str, ident: str) -> str:
    return f"{rig_root(rig)}/alive/{check_name('service', service)}/{check_name('id', ident)}"


def alive_of(rig: str, service: str) -> str:
    return f"{rig_root(rig)}/alive/{check_name('service', service)}/*"


def alive_all(rig: str) -> str:
    return f"{rig_root(rig)}/alive/**"


def everything(rig: str | None = None) -> str:
    return f"{ROOT}/**" if rig is None else f"{rig_root(rig)}/**"


# Which message type a concrete key carries: (pattern, type name). Used by monitor/record.
_KEY_TYPES = [
    (re.compile(r"^eyehand/[^/]+/camera/[^/]+/frame$"), "Frame"),
    (re.compile(r"^eyehand/[^/]+/robot/[^/]+/state$"), "JointState"),
    (re.compile(r"^eyehand/[^/]+/robot/[^/]+/command$"), "JointCommand"),
    (re.compile(r"^eyehand/[^/]+/robot/[^/]+/info$"), "RobotInfo"),
    (re.compile(r"^eyehand/[^/]+/robot/[^/]+/reset$"), "SimReset"),
    (re.compile(r"^eyehand/[^/]+/world/state$"), "WorldState"),
    (re.compile(r"^eyehand/[^/]+/reward/vector$"), "RewardVector"),
    (re.compile(r"^eyehand/[^/]+/reward/pair$"), "RewardPairQuery"),
    (re.compile(r"^eyehand/[^/]+/controller/status$"), "ControllerStatus"),
    (re.compile(r"^eyehand/[^/]+/controller/goal$"), "ServoGoal"),
]


def message_type_for(key: str) -> str | None:
    """The message type name a key carries, or None for keys outside the schema."""
    for pattern, name in _KEY_TYPES:
        if pattern.match(key):
            return name
    return None


def split_rig(key: str) -> str | None:
    parts = key.split("/")
    return parts[1] if len(parts) > 2 and parts[0] == ROOT else None
