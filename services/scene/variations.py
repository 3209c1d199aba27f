"""Task/environment variations of the paper's Table II, applied when a scene is built."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


VARIATIONS: dict[str, VariationDef] = {
    v.name: v
    for v in [
        VariationDef("change_target1", "target moved 45 mm and turned 20 deg", target_shift_m=0.045, target_yaw_deg=20.0),
        VariationDef("change_target2", "target moved 75 mm and turned 40 deg", target_shift_m=0.075, target_yaw_deg=40.0),
        VariationDef("background1", "a very messy background: clutter texture and objects", messy_background=True),
        VariationDef("background2", "one extra object near the target", extra_object=True),
        VariationDef("object_occlusion", "one face of the held object taped over", object_occluded=True),
        VariationDef("target_occlusion", "one face of the target taped over", target_occluded=True),
        VariationDef("change_illumination", "an extra light directly opposite the scene", extra_light=True),
    ]
}

NO_VARIATION = VariationDef("none", "the task as demonstrated")
