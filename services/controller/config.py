"""Settings of the controller service."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from services.controller.uvs import UVSSettings


class ControllerSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    robot: str | None = Field(None, description="robot id to drive; None: the first robot that appears")
    cameras: list[str] = Field(default_factory=lambda: ["main"], min_length=1, max_length=4)
    task_function: Literal["learned", "engineered"] = "learned"
    task: str = Field("stack_blocks", description="engineered: whose object/target colours to track")
    goal_images: list[Path] = Field(default_factory=list, description="engineered: an image of the goal per camera "
                                    "(PNG/JPG, or a video whose last frame is used, e.g. a demonstration)")
    uvs: UVSSettings = UVSSettings()
    autostart: bool = Field(True, description="start servoing as soon as a robot is there (else wait for a start goal)")
    move_timeout_s: float = Field(10.0, gt=0, le=600, description="longest wait for a command to settle")
    frame_timeout_s: float = Field(30.0, gt=0, le=600, description="longest wait for a frame showing the settled state")
    reward_timeout_s: float = Field(5.0, gt=0, le=600)
    once: bool = Field(False, description="exit after one finished servo run (scripts, evaluation)")
