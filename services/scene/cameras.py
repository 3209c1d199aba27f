"""The two fixed scene cameras and the pinhole model MuJoCo renders them with.

Cameras are fixed in the world (independent of task and robot), so pixel positions and the
workspace crop can be computed without a model; tests check this against MuJoCo's camera."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.tasks import ERROR_IMAGE_SIZE


@dataclass(frozen=True)
class CameraDef:
    """A look-at camera: position, point looked at, vertical field of view."""

    name: str
    pos: tuple[float, float, float]
    lookat: tuple[float, float, float]
    fovy_deg: float

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Right, up and forward unit vectors (MuJoCo cameras look along their -z)."""
        f = np.subtract(self.lookat, self.pos).astype(float)
        f /= np.linalg.norm(f)
        right = np.cross(f, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, f)
        return right, up, f

    def xyaxes(self) -> list[float]:
        right, up, _ = self.axes()
        return [*right.tolist(), *up.tolist()]


# `main`: a webcam in front of the table looking down at about 40 degrees; `side`: from +x,
# low, roughly orthogonal to `main`, so height above the table can be seen; `left`: front left,
# low, 50 degrees from `main`. The robot's fingers close along x, so from `side` a finger hides
# the held object, while `left` sees it between them: the second view for object-centred input
# (`eyehand train --focus`), which hides everything but the object and the target.
CAMERAS: dict[str, CameraDef] = {
    "main": CameraDef("main", pos=(0.10, -0.50, 0.52), lookat=(0.0, 0.02, 0.05), fovy_deg=40.0),
    "side": CameraDef("side", pos=(0.78, 0.06, 0.26), lookat=(0.0, 0.0, 0.07), fovy_deg=36.0),
    "left": CameraDef("left", pos=(-0.42, -0.58, 0.20), lookat=(0.0, 0.02, 0.07), fovy_deg=36.0),
}


def project(cam: CameraDef, points: np.ndarray, width: int = ERROR_IMAGE_SIZE, height: int = ERROR_IMAGE_SIZE) -> np.ndarray:
    """Pixel coordinates (u right, v down, origin top-left corner) of world points (..., 3).

    Points behind the camera give NaN."""
    pts = np.asarray(points, dtype=float)
    right, up, fwd = cam.axes()
    rel = pts - np.asarray(cam.pos)
    x, y, z = rel @ right, rel @ up, rel @ fwd
    f = 0.5 * height / np.tan(np.radians(cam.fovy_deg) / 2.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = 0.5 * width + f * x / z
        v = 0.5 * height - f * y / z
    out = np.stack([u, v], axis=-1)
    out[z <= 1e-9] = np.nan
    return out


def metres_per_pixel(cam: CameraDef, point: np.ndarray, height: int = ERROR_IMAGE_SIZE) -> float:
    """Size of one pixel at the depth of `point` (a scale for reading pixel errors)."""
    _, _, fwd = cam.axes()
    depth = float((np.asarray(point) - np.asarray(cam.pos)) @ fwd)
    return 2.0 * depth * np.tan(np.radians(cam.fovy_deg) / 2.0) / height
