"""Task/environment variations of the paper's Table II, applied when a scene is built."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.tasks import VARIATIONS as CATALOGUE

# change_target moves the target along this fixed table direction (toward the camera's left), so
# the workspace crop, computed once per task, contains every variation's goal.
SHIFT_DIR = np.array([-0.8, -0.6])


@dataclass(frozen=True)
class VariationDef:
    name: str
    description: str
    target_shift_m: float = 0.0
    target_yaw_deg: float = 0.0
    messy_background: bool = False
    extra_object: bool = False
    object_occluded: bool = False
    target_occluded: bool = False
    extra_light: bool = False

    def target_shift_xy(self) -> tuple[float, float]:
        s = self.target_shift_m * SHIFT_DIR
        return float(s[0]), float(s[1])


def _variation(name: str, **changes) -> VariationDef:
    """The catalogue's entry (schemas.tasks: name, description) with what it changes in the scene."""
    return VariationDef(name, CATALOGUE[name].description, **changes)


VARIATIONS: dict[str, VariationDef] = {
    v.name: v
    for v in [
        _variation("change_target1", target_shift_m=0.045, target_yaw_deg=20.0),
        _variation("change_target2", target_shift_m=0.075, target_yaw_deg=40.0),
        _variation("background1", messy_background=True),
        _variation("background2", extra_object=True),
        _variation("object_occlusion", object_occluded=True),
        _variation("target_occlusion", target_occluded=True),
        _variation("change_illumination", extra_light=True),
    ]
}
assert set(VARIATIONS) == set(CATALOGUE), "every catalogue variation is built here"

NO_VARIATION = VariationDef("none", "the task as demonstrated")
