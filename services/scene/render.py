"""Renderer: pixels of a scene snapshot from one of its cameras (its own model, built from the
spec carried in the snapshot). Create it in the thread that renders (OpenGL contexts are per thread)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from .cameras import CAMERAS  # noqa: E402
from .errors import SnapshotMismatch  # noqa: E402
from .scene import Scene  # noqa: E402
from .spec import SceneSpec  # noqa: E402

CARRIER_FILL = 128
"""Hidden carrier pixels turn this gray: the reward preprocess' focus fill, so object-centred and
carrier-hiding input read a covered pixel alike (a test keeps the two equal)."""


class Renderer:
    """Deterministic offscreen rendering of a scene (HxWx3 uint8 RGB). Shadows are off by default:
    with software OpenGL they cost ~3x the frame time (580x580: ~25 ms without, ~90 ms with)."""

    def __init__(self, spec: SceneSpec | dict, width: int = 580, height: int = 580, shadows: bool = False):
        self.scene = Scene(spec)
        self.spec = self.scene.spec
        self.width, self.height = int(width), int(height)
        self._r = mujoco.Renderer(self.scene.model, self.height, self.width)
        self._shadows = shadows

    def render(self, snapshot: dict | None = None, camera: str = "main", hide_carrier: bool = False,
               hide_scene: bool = False) -> np.ndarray:
        """Render `snapshot` (default: the scene's current state) from `camera` (main or side).

        hide_carrier: what carries the object (the robot, or a demonstrator's hand) turns
        CARRIER_FILL gray, read exactly off a segmentation pass, so a task function learned from
        people never sees the arm that servos and the arm is not the hand it learned from.
        hide_scene: everything but the task's object and target turns CARRIER_FILL (the carrier
        too): object-centred input for any colours, where the focus colours need saturated hues
        (plug_in's white socket has none)."""
        if camera not in CAMERAS:
            raise SnapshotMismatch(f"camera {camera!r} is not one of {sorted(CAMERAS)}")
        if snapshot is not None:
            self.scene.apply(snapshot)
        self._r.update_scene(self.scene.data, camera)
        self._r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self._shadows
        img = self._r.render()
        # np.where, not a boolean-mask assignment, which cost a visible share of a hidden frame
        if hide_scene:
            return np.where(self._geom_mask(self.scene.task_geoms)[..., None], img, np.uint8(CARRIER_FILL))
        if hide_carrier:
            return np.where(self.carrier_mask()[..., None], np.uint8(CARRIER_FILL), img)
        return img.copy()

    def carrier_mask(self) -> np.ndarray:
        """(H, W) bool: the carrier's pixels in the last rendered view (segmentation of the same scene)."""
        return self._geom_mask(self.scene.carrier_geoms)

    def _geom_mask(self, geoms: np.ndarray) -> np.ndarray:
        """(H, W) bool: the pixels of `geoms` in the last rendered view (a segmentation pass)."""
        self._r.enable_segmentation_rendering()
        try:
            seg = self._r.render()
        finally:
            self._r.disable_segmentation_rendering()
        return (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & np.isin(seg[..., 0], geoms)

    def close(self) -> None:
        self._r.close()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
