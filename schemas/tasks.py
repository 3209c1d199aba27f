"""The task catalogue and the success rule: plain data every part imports, with no MuJoCo.

The paper's four tasks (name, task DOF, what the demonstrator does, the object's and target's
colours) and Table II's variations. `services.scene` builds its MuJoCo geometry on these entries
(`services/scene/tasks.py`, `services/scene/variations.py`); the evaluation plan, the CLI and the
view read them from here. As dm_control keeps a task's termination on the task, the success rule
of a trial lives beside the tasks: `judge` is the one place that says what "within 20 px" means.
"""

from __future__ import annotations

from dataclasses import dataclass

RGB = tuple[float, float, float]

ERROR_IMAGE_SIZE = 580
"""Pixel errors are measured in a 580x580 `main` image, as in the paper."""

SUCCESS_PX = 20.0
"""The paper's Fig. 4 criterion: object within 20 px of the goal in the 580x580 `main` image."""
SUCCESS_3D_M = 0.01
"""Within 1 cm of the goal in 3D (one camera cannot see depth, so pixels alone can hide a miss)."""
SUCCESS_3D_LOOSE_M = 0.02
"""Within 2 cm in 3D."""


@dataclass(frozen=True)
class Task:
    """What a task is, apart from its geometry: its name, task DOF, description and colours."""

    name: str
    dof: int
    description: str
    object_rgb: RGB
    target_rgb: RGB


@dataclass(frozen=True)
class Variation:
    """A Table II variation of a scene, by name (what it changes is built by services.scene)."""

    name: str
    description: str


TASKS: dict[str, Task] = {t.name: t for t in [
    Task("stack_blocks", 3, "put the small red block on top of the blue target block",
         object_rgb=(0.85, 0.12, 0.10), target_rgb=(0.12, 0.32, 0.85)),
    Task("plug_in", 3, "plug the yellow plug into the white socket on a circuit board",
         object_rgb=(0.95, 0.72, 0.08), target_rgb=(0.93, 0.93, 0.90)),
    Task("screw_driver", 3, "point with the tip of a thin screwdriver at a small blue mark",
         object_rgb=(0.85, 0.22, 0.06), target_rgb=(0.10, 0.15, 0.70)),
    Task("plug_in_6dof", 6, "plug into a socket tilted 30 deg and turned 25 deg: position and orientation",
         object_rgb=(0.95, 0.72, 0.08), target_rgb=(0.93, 0.93, 0.90)),
]}

VARIATIONS: dict[str, Variation] = {v.name: v for v in [
    Variation("change_target1", "target moved 45 mm and turned 20 deg"),
    Variation("change_target2", "target moved 75 mm and turned 40 deg"),
    Variation("background1", "a very messy background: clutter texture and objects"),
    Variation("background2", "one extra object near the target"),
    Variation("object_occlusion", "one face of the held object taped over"),
    Variation("target_occlusion", "one face of the target taped over"),
    Variation("change_illumination", "an extra light directly opposite the scene"),
]}


def judge(pixel_error: float | None, error_3d_m: float | None) -> dict[str, bool]:
    """Success flags of one trial's end; a trial without a measured end counts as failed."""
    return {"success_px": pixel_error is not None and pixel_error < SUCCESS_PX,
            "success_3d": error_3d_m is not None and error_3d_m < SUCCESS_3D_M,
            "success_3d_2cm": error_3d_m is not None and error_3d_m < SUCCESS_3D_LOOSE_M}
