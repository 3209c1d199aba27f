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


# Every data key of a rig: name -> (path under eyehand/<rig>/ with {placeholders}, message type).
# The builders below and the key -> type lookup of monitor and record both come from this table.
KEYS: dict[str, tuple[str, str]] = {
    "camera_frame": ("camera/{camera}/frame", "Frame"),
    "robot_state": ("robot/{robot}/state", "JointState"),
    "robot_command": ("robot/{robot}/command", "JointCommand"),
    "robot_info": ("robot/{robot}/info", "RobotInfo"),  # queryable
    "robot_reset": ("robot/{robot}/reset", "SimReset"),  # queryable of simulated robots: SimReset -> JointState
    "world_state": ("world/state", "WorldState"),
    "reward_vector": ("reward/vector", "RewardVector"),
    "reward_pair": ("reward/pair", "RewardPairQuery"),  # queryable
    "controller_status": ("controller/status", "ControllerStatus"),
    "controller_goal": ("controller/goal", "ServoGoal"),  # queryable and subscribed
    "service_health": ("health/{service}", "Health"),  # {service}: <service>.<id>, e.g. robot.arm6
}
_PLACEHOLDER = re.compile(r"\{(\w+)\}")


def _key(name: str, rig: str, **parts: str) -> str:
    """A concrete key of the table; each part is checked as a name (`check_name`)."""
    path = KEYS[name][0]
    return f"{rig_root(rig)}/" + _PLACEHOLDER.sub(lambda m: check_name(m.group(1), parts[m.group(1)]), path)


def _any(name: str, rig: str) -> str:
    """The key expression of one table entry over every camera or robot (placeholders as `*`)."""
    return f"{rig_root(rig)}/" + _PLACEHOLDER.sub("*", KEYS[name][0])


def camera_frame(rig: str, camera: str) -> str:
    return _key("camera_frame", rig, camera=camera)


def camera_frames(rig: str) -> str:
    return _any("camera_frame", rig)


def robot_state(rig: str, robot: str) -> str:
    return _key("robot_state", rig, robot=robot)


def robot_command(rig: str, robot: str) -> str:
    return _key("robot_command", rig, robot=robot)


def robot_commands(rig: str) -> str:
    return _any("robot_command", rig)


def robot_info(rig: str, robot: str) -> str:
    return _key("robot_info", rig, robot=robot)


def robot_reset(rig: str, robot: str) -> str:
    """Queryable of simulated robots: SimReset -> JointState (evaluation)."""
    return _key("robot_reset", rig, robot=robot)


def world_state(rig: str) -> str:
    return _key("world_state", rig)


def reward_vector(rig: str) -> str:
    return _key("reward_vector", rig)


def reward_pair(rig: str) -> str:
    return _key("reward_pair", rig)


def controller_status(rig: str) -> str:
    return _key("controller_status", rig)


def controller_goal(rig: str) -> str:
    return _key("controller_goal", rig)


def service_health(rig: str, service: str) -> str:
    return _key("service_health", rig, service=service)


def service_healths(rig: str) -> str:
    return _any("service_health", rig)


def alive(rig: str, service: str, ident: str) -> str:
    return f"{rig_root(rig)}/alive/{check_name('service', service)}/{check_name('id', ident)}"


def alive_of(rig: str, service: str) -> str:
    return f"{rig_root(rig)}/alive/{check_name('service', service)}/*"


def alive_all(rig: str) -> str:
    return f"{rig_root(rig)}/alive/**"


def everything(rig: str | None = None) -> str:
    return f"{ROOT}/**" if rig is None else f"{rig_root(rig)}/**"


# Which message type a concrete key carries: (pattern, type name), from KEYS. Used by monitor/record.
_KEY_TYPES = [(re.compile(f"^{re.escape(ROOT)}/[^/]+/" + _PLACEHOLDER.sub("[^/]+", path) + "$"), type_name)
              for path, type_name in KEYS.values()]


def message_type_for(key: str) -> str | None:
    """The message type name a key carries, or None for keys outside the schema."""
    for pattern, name in _KEY_TYPES:
        if pattern.match(key):
            return name
    return None


def split_rig(key: str) -> str | None:
    parts = key.split("/")
    return parts[1] if len(parts) > 2 and parts[0] == ROOT else None
