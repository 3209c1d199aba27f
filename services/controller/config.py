"""Settings of the controller service.

The controller knows nothing of a simulated scene: the engineered task function tracks the two
colours its settings name (`object_rgb`, `target_rgb`). Whoever starts it with a catalogue task
(`--task`, the eval harness) has them filled in from `task_colours`, plain data in schemas.tasks.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.tasks import TASKS
from services.controller.features import RGB
from services.controller.uvs import UVSSettings


def task_colours(task: str) -> tuple[RGB, RGB]:
    """The object's and the target's colour (0-255 RGB) of a catalogue task."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}: one of {', '.join(sorted(TASKS))}")
    t = TASKS[task]
    return tuple(round(255 * c) for c in t.object_rgb), tuple(round(255 * c) for c in t.target_rgb)


class ControllerSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    robot: str | None = Field(None, description="robot id to drive; None: the first robot that appears")
    cameras: list[str] = Field(default_factory=lambda: ["main"], min_length=1, max_length=4)
    task_function: Literal["learned", "engineered"] = "learned"
    object_rgb: RGB | None = Field(None, description="engineered: colour (0-255 RGB) of the object to move")
    target_rgb: RGB | None = Field(None, description="engineered: colour (0-255 RGB) of the target it goes to")
    goal_images: list[Path] = Field(default_factory=list, description="engineered: an image of the goal per camera "
                                    "(PNG/JPG, or a video whose last frame is used, e.g. a demonstration)")
    learned_signal: Literal["reward", "potential", "auto"] = Field(
        "auto", description="learned: servo on the reward R(a -> b) (the paper's), or on each view's goal level - "
        "potential as an error to drive to zero (needs models with a goal level), or auto: the potential where "
        "the models have a goal level, going on on the reward where it stalls with less than half its way made, "
        "else the reward")
    level_tolerance: float = Field(0.3, gt=0, description="learned potential: converged when every view's error "
                                   "norm is within this")
    level_optimum: float = Field(0.8, ge=0, description="learned potential: where no step gains any more, converged "
                                 "when the best pose's error norm is within this in every view (0: never)")
    uvs: UVSSettings = UVSSettings()
    autostart: bool = Field(True, description="start servoing as soon as a robot is there (else wait for a start goal)")
    move_timeout_s: float = Field(10.0, gt=0, le=600, description="longest wait for a command to settle")
    frame_timeout_s: float = Field(30.0, gt=0, le=600, description="longest wait for a frame showing the settled state")
    reward_timeout_s: float = Field(5.0, gt=0, le=600)
    once: bool = Field(False, description="exit after one finished servo run (scripts, evaluation)")

    @model_validator(mode="after")
    def _colours(self) -> ControllerSettings:
        if self.task_function == "engineered" and (self.object_rgb is None or self.target_rgb is None):
            raise ValueError("the engineered task function needs object_rgb and target_rgb (the colours it tracks)")
        return self
