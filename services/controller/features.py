"""Colour-blob image features for the engineered baseline (point-to-point UVS).

The classic method the learned task function replaces: segment the held object and the target by
their nominal colour, take the object's centroid as the feature f and a point on the target as the
goal f*, per camera, cameras stacked (d = 2 per camera). The servo drives e = f* - f to zero.

Colour matching (``mode``):

- ``"chroma"`` (default): a pixel matches when the angle between its RGB vector and the nominal
  colour is at most ``tol`` degrees and its brightness is between ``min_gain`` and ``max_gain``
  times the nominal one. Shading scales a lit face's RGB roughly uniformly, so the angle stays
  small on a block's dark side where a per-channel test fails; very dark pixels, whose hue is
  noise, are excluded by ``min_gain``.
- ``"rgb"``: every channel within ``tol`` (0..255) of the nominal colour. Exact for flat colours.

Of the matching pixels only the largest 8-connected component counts, so specks of a similar
colour elsewhere (background texture, reflections) do not pull the centroid.

Goal point (image v grows downward): f* = (u_t + offset_px[0],
v_t - goal_frac * h_t - lift_frac * h_o + offset_px[1]) where (u_t, v_t) is the target's centroid,
h_t its bounding-box height and h_o the object's. With the defaults goal_frac = lift_frac = 0.5
this is the target's top-centre raised by half the object's height: where the centre of a block
resting on top of the target appears in a roughly side-on view. It is an image-space guess of a 3D
goal; with a steep camera or a perspective-foreshortened target tune goal_frac/offset_px (or take
f* from the scene's projected goal). Compute f* once, with the object away from the target, and
keep it: a held object in front of the target occludes part of it and moves its centroid.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


class FeatureError(ValueError):
    """An image or a feature setting is unusable; names the bad value and what is allowed."""


class BlobNotFound(FeatureError):
    """A colour blob is not visible (occluded, out of view or the wrong colour) in a camera image."""


RGB = tuple[int, int, int]


@dataclass(frozen=True)
class Blob:
    """The largest connected component of matching pixels: centroid (u, v), area, bounding box."""

    u: float
    v: float
    area: int
    x: int
    y: int
    w: int
    h: int


class ColourMatch(BaseModel):
    """How pixels are matched to a nominal colour."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: Literal["chroma", "rgb"] = "chroma"
    """chroma: angle between colour vectors plus a brightness gate; rgb: per-channel distance."""
    tol: float = Field(10.0, gt=0)
    """chroma: degrees (0..90]; rgb: per-channel difference (0..255]."""
    min_gain: float = Field(0.3, ge=0, le=1)
    """chroma: darkest match as a fraction of the nominal brightness."""
    max_gain: float = Field(3.0, ge=1)
    """chroma: brightest match as a multiple of the nominal brightness."""
    min_area: int = Field(4, ge=1)
    """Components smaller than this many pixels are not a blob."""

    @model_validator(mode="after")
    def _tol_range(self) -> ColourMatch:
        top = 90.0 if self.mode == "chroma" else 255.0
        if self.tol > top:
            raise ValueError(f"tol={self.tol} is out of range (0, {top}] for mode={self.mode!r}")
        return self


def _check_rgb(name: str, rgb: Sequence[int]) -> np.ndarray:
    c = np.asarray(rgb, dtype=float)
    if c.shape != (3,) or not np.all((c >= 0) & (c <= 255)):
        raise FeatureError(f"{name}={tuple(rgb)!r} must be three values in 0..255")
    return c


def _check_image(img: np.ndarray) -> np.ndarray:
    if not isinstance(img, np.ndarray) or img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        desc = f"{img.dtype} {img.shape}" if isinstance(img, np.ndarray) else type(img).__name__
        raise FeatureError(f"image must be an HxWx3 uint8 RGB array, got {desc}")
    return img


def colour_mask(img_rgb: np.ndarray, rgb: Sequence[int], match: ColourMatch | None = None) -> np.ndarray:
    """Boolean HxW mask of the pixels matching ``rgb``."""
    match = match or ColourMatch()
    img = _check_image(img_rgb)
    c = _check_rgb("rgb", rgb)
    if match.mode == "rgb":
        diff = np.abs(img.astype(np.int16) - c.astype(np.int16))
        return np.all(diff <= match.tol, axis=2)
    cn = float(np.linalg.norm(c))
    if cn == 0:
        raise FeatureError("rgb=(0, 0, 0) has no hue; use mode='rgb' for black")
    px = img.astype(np.float32)
    norm = np.sqrt(np.einsum("hwc,hwc->hw", px, px))
    cos = np.einsum("hwc,c->hw", px, (c / cn).astype(np.float32)) / np.maximum(norm, 1e-6)
    bright = (norm >= match.min_gain * cn) & (norm <= match.max_gain * cn) & (norm > 0)
    return bright & (cos >= np.cos(np.deg2rad(match.tol)))


def find_blob(img_rgb: np.ndarray, rgb: Sequence[int], match: ColourMatch | None = None) -> Blob | None:
    """The largest 8-connected blob of colour ``rgb``, or None when none has min_area pixels."""
    match = match or ColourMatch()
    mask = colour_mask(img_rgb, rgb, match).astype(np.uint8)
    n, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    i = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    area = int(stats[i, cv2.CC_STAT_AREA])
    if area < match.min_area:
        return None
    x, y, w, h = (
        int(stats[i, k]) for k in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT)
    )
    return Blob(u=float(centroids[i, 0]), v=float(centroids[i, 1]), area=area, x=x, y=y, w=w, h=h)


def blob_centroid(
    img_rgb: np.ndarray, rgb: Sequence[int], tol: float = 10.0, mode: Literal["chroma", "rgb"] = "chroma"
) -> tuple[float, float] | None:
    """Centroid (u, v) in pixels (u right, v down) of the largest blob of colour ``rgb``, or None."""
    blob = find_blob(img_rgb, rgb, ColourMatch(mode=mode, tol=tol))
    return None if blob is None else (blob.u, blob.v)


class PointToPointSettings(BaseModel):
    """Object and target colours and where on the target the object should end."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    object_rgb: RGB
    target_rgb: RGB
    match: ColourMatch = ColourMatch()
    goal_frac: float = Field(0.5, ge=-2, le=2)
    """Goal height above the target's centroid in target heights (0.5 = its top edge)."""
    lift_frac: float = Field(0.5, ge=-2, le=2)
    """Extra height in object heights (0.5 = the object's centre when resting on the goal)."""
    offset_px: tuple[float, float] = (0.0, 0.0)
    """Fixed (du, dv) added to the goal, pixels."""

    @field_validator("object_rgb", "target_rgb")
    @classmethod
    def _rgb_range(cls, v: RGB) -> RGB:
        if not all(0 <= x <= 255 for x in v):
            raise ValueError(f"{v!r} must be three values in 0..255")
        return v

    @model_validator(mode="after")
    def _distinct(self) -> PointToPointSettings:
        if self.object_rgb == self.target_rgb:
            raise ValueError(f"object_rgb and target_rgb are both {self.object_rgb}: they must differ")
        return self


@dataclass(frozen=True)
class PointMeasurement:
    """Features f, goal f* and error e = f* - f, each 2 values per camera, cameras stacked."""

    f: np.ndarray
    f_star: np.ndarray
    e: np.ndarray


class PointToPoint:
    """Point-to-point task: object centroid to a goal point on the target, in every camera."""

    def __init__(self, settings: PointToPointSettings) -> None:
        self.settings = settings

    def _blob(self, img: np.ndarray, which: Literal["object", "target"], cam: int) -> Blob:
        s = self.settings
        blob = find_blob(img, s.object_rgb if which == "object" else s.target_rgb, s.match)
        if blob is None:
            colour = s.object_rgb if which == "object" else s.target_rgb
            raise BlobNotFound(f"{which} blob of colour {colour} not found in camera {cam}")
        return blob

    def features(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """f: the object's centroid (u, v) per camera, stacked."""
        if not images:
            raise FeatureError("need at least one camera image")
        return np.array(
            [c for i, img in enumerate(images) for c in self._centre(self._blob(img, "object", i))]
        )

    def goal(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """f*: the goal point per camera, stacked (see the module docstring for the choice)."""
        if not images:
            raise FeatureError("need at least one camera image")
        s = self.settings
        out = []
        for i, img in enumerate(images):
            t = self._blob(img, "target", i)
            o = self._blob(img, "object", i)
            out += [t.u + s.offset_px[0], t.v - s.goal_frac * t.h - s.lift_frac * o.h + s.offset_px[1]]
        return np.array(out)

    def measure(self, images: Sequence[np.ndarray], goal: np.ndarray | None = None) -> PointMeasurement:
        """f, f* (``goal`` if given, else measured in these images) and e = f* - f."""
        f = self.features(images)
        f_star = self.goal(images) if goal is None else np.asarray(goal, dtype=float)
        if f_star.shape != f.shape:
            raise FeatureError(f"goal has shape {f_star.shape}, features {f.shape}: camera count differs")
        return PointMeasurement(f=f, f_star=f_star, e=f_star - f)

    @staticmethod
    def _centre(blob: Blob) -> tuple[float, float]:
        return blob.u, blob.v
