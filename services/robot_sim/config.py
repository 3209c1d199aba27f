"""Settings of the robot simulator service."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from schemas import keys


class RobotSimSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    robot: str = "arm6"
    task: str = "stack_blocks"
    variation: str | None = None
    seed: int = Field(0, ge=0, le=2**31 - 1)
    clock: Literal["realtime", "lockstep"] = "realtime"
    id: str | None = Field(None, description="robot id in keys (default: the robot's model name)")
    max_step: float = Field(0.1, gt=0, le=1.0, description="largest change of any joint target per command (rad or m)")
    watchdog_s: float = Field(0.5, gt=0, le=60, description="realtime: hold position when no command came for this long while moving")
    max_command_age_s: float = Field(2.0, gt=0, le=60, description="commands stamped longer ago than this are refused as stale")
    max_clock_skew_s: float = Field(0.5, ge=0, le=10, description="commands stamped further ahead of this clock are refused")
    handover_s: float = Field(1.0, gt=0, le=60, description="another controller session may take over the robot once "
                              "the current one sent no command for this long")
    allow_reset: bool = Field(False, description="answer robot/<id>/reset queries (evaluation): off, any peer on the bus "
                              "could move the robot and its scene back to a start pose")
    settle_timeout_s: float = Field(2.0, gt=0, le=30, description="simulated seconds a motion may take to settle")
    state_hz: float = Field(50, gt=0, le=1000)
    world_hz: float = Field(60, gt=0, le=1000)

    def robot_id(self) -> str:
        from pathlib import Path

        return keys.check_name("robot", self.id or Path(self.robot).stem)
