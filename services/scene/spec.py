"""SceneSpec: everything that determines a scene model. Building the same spec twice gives
the same model, so a camera process can rebuild the world from the spec in world state."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

Carrier = Literal["robot", "hand", "gripper-tool"]


class HandLook(BaseModel):
    """Appearance of the demonstrator's hand (and forearm)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    skin_rgb: tuple[float, float, float] = (0.87, 0.67, 0.55)
    sleeve_rgb: tuple[float, float, float] = (0.25, 0.30, 0.42)
    scale: float = Field(1.0, ge=0.7, le=1.4, description="overall hand size factor")
    finger_length: float = Field(1.0, ge=0.7, le=1.4, description="finger length factor")
    finger_spread_deg: float = Field(8.0, ge=0.0, le=30.0, description="fan angle between fingers")

    @field_validator("skin_rgb", "sleeve_rgb")
    @classmethod
    def _unit_rgb(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(0.0 <= c <= 1.0 for c in v):
            raise ValueError(f"colour {v} must have components in [0, 1]")
        return v


class SceneSpec(BaseModel):
    """Robot, task, variation and seed of a scene (and, for demonstrations, the carrier)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    robot: str = Field("arm6", description="robot name (see ROBOTS) or path to an MJCF file")
    task: str = "stack_blocks"
    variation: str | None = None
    seed: int = Field(0, ge=0, le=2**31 - 1, description="default seed of reset()")
    carrier: Carrier = Field(
        "robot", description="what holds the object: the robot, or a demonstrator's hand / hand-held gripper"
    )
    hand: HandLook | None = Field(None, description="demonstrator look; None = the fixed default look")

    @field_validator("robot")
    @classmethod
    def _known_robot(cls, v: str) -> str:
        from .robots import ROBOTS

        if v in ROBOTS:
            return v
        p = Path(v)
        if p.suffix == ".xml" and p.is_file():
            return v
        raise ValueError(f"robot {v!r} is neither one of {sorted(ROBOTS)} nor an existing .xml file")

    @field_validator("task")
    @classmethod
    def _known_task(cls, v: str) -> str:
        from .tasks import TASKS

        if v not in TASKS:
            raise ValueError(f"task {v!r} is not one of {sorted(TASKS)}")
        return v

    @field_validator("variation")
    @classmethod
    def _known_variation(cls, v: str | None) -> str | None:
        from .variations import VARIATIONS

        if v is not None and v not in VARIATIONS:
            raise ValueError(f"variation {v!r} is not None or one of {sorted(VARIATIONS)}")
        return v
