"""Frame preprocessing shared by training and the live reward service.

A camera frame (H, W, 3) RGB uint8 becomes a small (C, size, size) uint8 image: optional fixed
crop of the workspace, optional focus on named colours, INTER_AREA resize, optional grayscale. Two prepared frames a, b give a
state change ``(b - a) mod 256`` (uint8 wrap-around, like PIL ``ImageChops.subtract_modulo``).

The same ``Preprocess`` object must be used at training and at run time: a model stores its
``PreprocessSettings`` in its sidecar and the runner rebuilds them from there.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, field_validator, model_validator


class PreprocessError(ValueError):
    """A frame or a preprocess setting is unusable; names the bad value and what is allowed."""


# A pixel belongs to a focus colour when its hue and saturation are near the colour's (OpenCV
# HSV units: hue 0..179, saturation 0..255). Value is left free: shading changes brightness, not
# hue or saturation. Saturation separates colours of one hue: stack_blocks' target (219) from the
# arm6 links' blue (150-163), and the red block (225) from skin (under 150).
FOCUS_HUE_TOL = 6
FOCUS_SAT_TOL = 40
FOCUS_MIN_VALUE = 30  # darker pixels have no reliable hue
MIN_FOCUS_SATURATION = 0.35
FOCUS_FILL = 128


def saturation(rgb) -> float:
    hi = max(rgb)
    return 0.0 if hi <= 0 else 1.0 - min(rgb) / hi


def focus_refs(colours) -> list[tuple[float, float]]:
    """(hue, saturation) in OpenCV uint8 HSV units of each RGB 0..1 colour (once per settings)."""
    refs = []
    for rgb in colours:
        ref = cv2.cvtColor(np.array([[rgb]], np.float32), cv2.COLOR_RGB2HSV)[0, 0]
        refs.append((ref[0] / 2.0, ref[1] * 255.0))  # float HSV: hue in degrees, saturation 0..1
    return refs


def focus_mask(img_rgb: np.ndarray, refs: list[tuple[float, float]]) -> np.ndarray:
    """(H, W) bool: pixels whose hue and saturation match one of `refs` (from focus_refs)."""
    hsv = cv2.cvtColor(img_rgb, cv2.COLOR_RGB2HSV)
    h, s, v = cv2.split(hsv)
    # The tests per channel value as 256-entry tables (the same comparisons, on every uint8 value):
    # a table lookup per pixel instead of a dozen whole-image numpy passes, on the reward service's
    # hot path (every frame of every camera).
    keep = np.zeros(img_rgb.shape[:2], np.uint8)
    for hue_ok, sat_ok in _focus_tables(refs):
        keep |= cv2.LUT(h, hue_ok) & cv2.LUT(s, sat_ok)
    return (keep & cv2.LUT(v, _VALUE_OK)).view(bool)


def _focus_tables(refs: list[tuple[float, float]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per ref, (hue matches, saturation matches) as uint8 0/1 tables over the channel's 256 values."""
    values = np.arange(256, dtype=np.int16)
    out = []
    for ref_h, ref_s in refs:
        dh = np.abs(values - ref_h)
        dh = np.minimum(dh, 180 - dh)  # hue is circular
        out.append(((dh <= FOCUS_HUE_TOL).astype(np.uint8), (np.abs(values - ref_s) <= FOCUS_SAT_TOL).astype(np.uint8)))
    return out


_VALUE_OK = (np.arange(256) >= FOCUS_MIN_VALUE).astype(np.uint8)  # darker pixels have no reliable hue


KEPT_MIN_DIFF = 12
"""A prepared pixel is kept (not the focus fill) when a channel differs from the fill by more:
resizing blends the object's edge with the fill, so a few levels of difference are edge noise."""


def object_masks(frames: np.ndarray, focus: tuple[tuple[float, float, float], ...]) -> np.ndarray:
    """(N, H, W) bool: object pixels of prepared RGB frames (N, 3, H, W) uint8 under focus.

    A kept pixel belongs to the focus colour of nearest hue; the first colour is the object's."""
    if frames.ndim != 4 or frames.shape[1] != 3:
        raise ValueError(f"object masks need RGB frames (N, 3, H, W), got {frames.shape}")
    if not focus:
        raise ValueError("object masks need object-centred input (focus colours)")
    hues = np.array([2.0 * h for h, _ in focus_refs(focus)])  # OpenCV hue units (0..180) -> degrees
    out = np.zeros((frames.shape[0], *frames.shape[2:]), bool)
    kept_all = kept_pixels(frames)
    for i, f in enumerate(frames):
        hwc = np.ascontiguousarray(f.transpose(1, 2, 0))
        kept = kept_all[i]
        hue = cv2.cvtColor(hwc, cv2.COLOR_RGB2HSV_FULL)[..., 0].astype(np.float32) * (360.0 / 256.0)
        d = np.abs(hue[..., None] - hues)
        d = np.minimum(d, 360.0 - d)
        out[i] = kept & (np.argmin(d, -1) == 0)
    return out


def colour_masks(frames: np.ndarray, rgb: tuple[float, float, float]) -> np.ndarray:
    """(N, H, W) bool: object pixels of prepared whole RGB frames (N, 3, H, W) uint8 by the object's
    colour alone (carrier-hidden input, where nothing else is gray-filled: the hue test of focus)."""
    if frames.ndim != 4 or frames.shape[1] != 3:
        raise ValueError(f"colour masks need RGB frames (N, 3, H, W), got {frames.shape}")
    refs = focus_refs([rgb])
    return np.stack([focus_mask(np.ascontiguousarray(f.transpose(1, 2, 0)), refs) for f in frames]) \
        if len(frames) else np.zeros((0, *frames.shape[2:]), bool)


def kept_pixels(frames: np.ndarray) -> np.ndarray:
    """(N, H, W) bool: pixels of prepared object-centred RGB frames (N, 3, H, W) uint8 that are not the fill."""
    return (np.abs(frames.astype(np.int16) - FOCUS_FILL) > KEPT_MIN_DIFF).any(1)


def moving_masks(frames: np.ndarray, demo_of: np.ndarray, static_share: float = 0.5) -> np.ndarray:
    """(N, H, W) bool: object pixels of prepared scene-hidden frames (N, 3, H, W) uint8, by motion, not
    colour: the target stands still through a demo, so a pixel kept in more than `static_share` of its
    demo's frames is the target's and the other kept pixels are the object's (its colour may be any:
    plug_in's plug carries gray prongs and a black cable beside its yellow body). Where the object
    covers the target the covered part reads as target: such frames touch the target, which the away
    negatives skip. demo_of: (N,) each frame's demo."""
    if frames.ndim != 4 or frames.shape[1] != 3 or len(demo_of) != len(frames):
        raise ValueError(f"moving masks need RGB frames (N, 3, H, W) and one demo index each, got {frames.shape} "
                         f"and {len(demo_of)}")
    kept = kept_pixels(frames)
    out = np.zeros_like(kept)
    for d in np.unique(demo_of):
        at = demo_of == d
        static = cv2.dilate((kept[at].mean(0) > static_share).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        out[at] = kept[at] & ~static
    return out


class PreprocessSettings(BaseModel):
    """How raw frames become network input."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    size: int = 128
    """Side of the square network input in pixels (8..512)."""
    colour: Literal["gray", "rgb"] = "rgb"
    """gray: one channel; rgb: three channels."""
    crop: tuple[int, int, int, int] | None = None
    """Fixed workspace crop (x0, y0, x1, y1) in source pixels, applied before resizing."""
    gap: int = 2
    """Frame gap k of the training samples ds+ = s[t+k] - s[t] (1..64)."""
    focus: tuple[tuple[float, float, float], ...] = ()
    """Object-centred input: keep only pixels of these RGB colours (0..1; the task's object and
    target), everything else turns mid-gray. Hides what carries the object, so a model trained on
    a bare hand sees the same input when the robot's arm carries it (empty: off)."""
    carrier_hidden: bool = False
    """The frames come with their carrier (hand, tool or robot) already painted the focus fill:
    demos made with ``--hide-carrier`` and the sim camera's ``--hide-carrier``. Preprocessing
    changes nothing for it; a model trained so must be fed such frames, and its checks render so."""
    scene_hidden: bool = False
    """The frames show only the task's object and target, everything else already the focus fill
    (demos and the sim camera with ``--hide-scene``; implies carrier_hidden): object-centred input
    that needs no hues, so a pale target (plug_in's white socket) stays in it."""

    @field_validator("size")
    @classmethod
    def _size_range(cls, v: int) -> int:
        if not 8 <= v <= 512:
            raise ValueError(f"size {v} is out of range: use 8..512 pixels")
        return v

    @field_validator("gap")
    @classmethod
    def _gap_range(cls, v: int) -> int:
        if not 1 <= v <= 64:
            raise ValueError(f"gap {v} is out of range: use 1..64 frames")
        return v

    @field_validator("focus")
    @classmethod
    def _focus_colours(cls, v: tuple[tuple[float, float, float], ...]) -> tuple[tuple[float, float, float], ...]:
        for rgb in v:
            if not all(0.0 <= c <= 1.0 for c in rgb):
                raise ValueError(f"focus colour {rgb} is invalid: RGB components in 0..1")
            if saturation(rgb) < MIN_FOCUS_SATURATION:
                raise ValueError(f"focus colour {rgb} is too pale to pick out by hue (saturation "
                                 f"{saturation(rgb):.2f} < {MIN_FOCUS_SATURATION}): leave it out")
        return v

    @model_validator(mode="after")
    def _scene_hides_carrier(self) -> PreprocessSettings:
        if self.scene_hidden and not self.carrier_hidden:
            raise ValueError("scene_hidden frames hide their carrier too: set carrier_hidden as well")
        return self

    @model_validator(mode="after")
    def _crop_box(self) -> PreprocessSettings:
        if self.crop is not None:
            x0, y0, x1, y1 = self.crop
            if x0 < 0 or y0 < 0 or x1 <= x0 or y1 <= y0:
                raise ValueError(f"crop {self.crop} is invalid: need 0 <= x0 < x1 and 0 <= y0 < y1")
        return self

    @property
    def render_flags(self) -> dict[str, bool]:
        """The simulator renderer's options (Renderer.render) that make the frames this input expects,
        as the sim camera's --hide-carrier / --hide-scene do."""
        return {"hide_carrier": self.carrier_hidden, "hide_scene": self.scene_hidden}

    @property
    def object_centred(self) -> bool:
        """Whether everything but the object and the target reads as the focus fill (focus colours, or
        frames with the scene hidden): moved copies of the object leave only the fill behind."""
        return bool(self.focus) or self.scene_hidden

    @property
    def channels(self) -> int:
        return 1 if self.colour == "gray" else 3


class Preprocess:
    """Turns RGB uint8 camera frames into small (C, size, size) uint8 images."""

    def __init__(self, settings: PreprocessSettings | None = None, **overrides):
        if settings is None:
            settings = PreprocessSettings(**overrides)
        elif overrides:
            settings = settings.model_copy(update=overrides)
            settings = PreprocessSettings.model_validate(settings.model_dump())
        self.settings = settings
        self._focus_refs = focus_refs(settings.focus)  # not per frame: prep is the service's hot path

    @property
    def shape(self) -> tuple[int, int, int]:
        s = self.settings
        return (s.channels, s.size, s.size)

    def prep(self, frame_rgb: np.ndarray) -> np.ndarray:
        """One frame (H, W, 3) uint8 RGB -> (C, size, size) uint8, C-contiguous."""
        if not isinstance(frame_rgb, np.ndarray) or frame_rgb.dtype != np.uint8:
            raise PreprocessError(
                f"frame must be a uint8 numpy array, got {type(frame_rgb).__name__} "
                f"{getattr(frame_rgb, 'dtype', '')}"
            )
        if frame_rgb.ndim != 3 or frame_rgb.shape[2] != 3:
            raise PreprocessError(f"frame shape {frame_rgb.shape} is invalid: need (H, W, 3) RGB")
        s = self.settings
        img = frame_rgb
        if s.crop is not None:
            x0, y0, x1, y1 = s.crop
            h, w = img.shape[:2]
            if x1 > w or y1 > h:
                raise PreprocessError(f"crop {s.crop} does not fit a {w}x{h} frame: need x1 <= {w}, y1 <= {h}")
            img = img[y0:y1, x0:x1]
        if s.focus:
            # At source resolution, before the resize, so the mask follows the object's edges.
            img = cv2.copyTo(img, focus_mask(img, self._focus_refs).view(np.uint8), np.full_like(img, FOCUS_FILL))
        # INTER_AREA averages the covered source pixels: no aliasing of the fine texture of a
        # 580 px frame, and it is the fastest good-quality downscale in OpenCV.
        img = cv2.resize(img, (s.size, s.size), interpolation=cv2.INTER_AREA)
        if s.colour == "gray":
            img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)[None]
        else:
            img = np.ascontiguousarray(img.transpose(2, 0, 1))
        return img

    def prep_many(self, frames) -> np.ndarray:
        """An iterable of frames -> (N, C, size, size) uint8."""
        out = [self.prep(f) for f in frames]
        if not out:
            return np.zeros((0, *self.shape), np.uint8)
        return np.stack(out)

    def state_change(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return state_change(a, b)


def state_change(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(b - a) mod 256 on uint8 images of equal shape (wrap-around subtraction)."""
    if a.dtype != np.uint8 or b.dtype != np.uint8:
        raise PreprocessError(f"state_change needs uint8 images, got {a.dtype} and {b.dtype}")
    if a.shape != b.shape:
        raise PreprocessError(f"state_change needs equal shapes, got {a.shape} and {b.shape}")
    # uint8 arithmetic in numpy wraps modulo 256, which is exactly subtract_modulo.
    return np.subtract(b, a, dtype=np.uint8)
