"""Errors of the scene domain (robots, tasks, physics, rendering)."""

from __future__ import annotations


class SceneError(Exception):
    """Base class of every scene error."""


class RobotConventionError(SceneError):
    """A robot MJCF file breaks the robot convention (services/robot_sim/robots/README.md)."""


class UnsupportedTask(SceneError):
    """The task cannot be done by this robot (e.g. a 6-DOF task on a 3-DOF robot)."""


class InvalidCommand(SceneError, ValueError):
    """A joint target has the wrong shape or holds NaN or inf."""


class IKError(SceneError):
    """Inverse kinematics did not reach the target within tolerance."""


class SnapshotMismatch(SceneError, ValueError):
    """A snapshot does not fit the model it is rendered with (other spec or sizes)."""


class NoRobot(SceneError):
    """A robot operation was asked of a scene built without a robot (a demonstration scene)."""
