"""The MuJoCo world of eyehand (pure, no bus): robots, tasks, variations, physics, rendering,
errors and demonstration videos."""

from .cameras import CAMERAS, ERROR_IMAGE_SIZE, CameraDef, project
from .errors import (
                     IKError,
                     InvalidCommand,
                     NoRobot,
                     RobotConventionError,
                     SceneError,
                     SnapshotMismatch,
                     UnsupportedTask,
)
from .render import Renderer
from .robots import ROBOTS, RobotInfo, check_robot
from .scene import Errors, Scene, workspace_box
from .spec import HandLook, SceneSpec
from .tasks import TASKS, TaskDef
from .variations import VARIATIONS, VariationDef
from .world import World

__all__ = ["CAMERAS", "ERROR_IMAGE_SIZE", "CameraDef", "Errors", "HandLook", "IKError", "InvalidCommand", "NoRobot",
           "ROBOTS", "Renderer", "RobotConventionError", "RobotInfo", "Scene", "SceneError", "SceneSpec",
           "SnapshotMismatch", "TASKS", "TaskDef", "UnsupportedTask", "VARIATIONS", "VariationDef", "World",
           "check_robot", "project", "workspace_box"]
