"""The engineered baseline as a task function: colour-blob point-to-point features
(services/controller/features.py) with the goal taught by showing (a goal image per camera).

The colours come from the controller's settings; nothing here knows a simulated scene.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from services.controller.features import PointToPoint, PointToPointSettings
from services.controller.servo import Capture, Rig, ServoError

log = logging.getLogger("eyehand.controller")


def point_to_point_for(object_rgb: Sequence[int], target_rgb: Sequence[int]) -> PointToPoint:
    return PointToPoint(PointToPointSettings(object_rgb=tuple(object_rgb), target_rgb=tuple(target_rgb)))


def load_goal_image(path) -> np.ndarray:
    """RGB image from a PNG/JPG, or the last frame of a video (a demonstration ends at the goal)."""
    import cv2

    if not Path(path).is_file():
        raise ServoError(f"goal image {path} does not exist")
    img = cv2.imread(str(path))
    if img is None:
        cap = cv2.VideoCapture(str(path))
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        cap.set(cv2.CAP_PROP_POS_FRAMES, max(n - 1, 0))
        ok, img = cap.read()
        cap.release()
        if not ok:
            raise ServoError(f"goal image {path} is neither an image nor a readable video")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


class EngineeredTaskFunction:
    """The classic baseline: colour-blob point-to-point features, f* fixed once it is valid.

    f* = target centroid + the object-minus-target offset seen in a goal image (for instance the
    last frame of a demonstration: "teaching by showing" the desired feature configuration), one
    offset per camera; without goal images, the feature module's geometric guess is used.

    f* is only *valid* when taught and measured with what it is pinned to in view: the target's
    bottom edge. A held object in front of the target hides part of it and moves that; until f* is
    valid it is re-measured in every new view and the servo may not claim convergence. The
    geometric guess is never valid: it is a 2D guess of a 3D goal, tens of pixels off in `main`
    (a `converged` that far from the goal was once seen after a hot swap).
    """

    target = "error"
    needs_images = True
    # Object and target blobs closer than this (bounding boxes, pixels) count as overlapping.
    CLEAR_PX = 3

    def __init__(self, p2p: PointToPoint, goal_offsets: list[np.ndarray] | None = None):
        self.p2p = p2p
        self.goal_offsets = goal_offsets
        self.f_star: np.ndarray | None = None
        self.goal_valid = False

    @staticmethod
    def target_anchor(p2p: PointToPoint, images: Sequence[np.ndarray]) -> np.ndarray:
        """The bottom centre of the target's blob per camera, stacked: where the goal is pinned.

        Not the centroid: in a goal image the object sits on the target and hides its top, which
        moves the centroid but not the bottom edge (pinned to the centroid, the goal features of
        two views disagreed: a floor the servo could not get under)."""
        out = []
        for i, img in enumerate(images):
            t = p2p._blob(img, "target", i)
            out += [t.x + t.w / 2, float(t.y + t.h)]
        return np.array(out)

    @classmethod
    def offsets_from_goal_images(cls, p2p: PointToPoint, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        return list((p2p.features(images) - cls.target_anchor(p2p, images)).reshape(-1, 2))

    def _clear(self, images: Sequence[np.ndarray]) -> bool:
        """In every camera the object's blob keeps clear of the target's bottom edge (an object
        resting on top hides only the top)."""
        m = self.CLEAR_PX
        for i, img in enumerate(images):
            o, t = self.p2p._blob(img, "object", i), self.p2p._blob(img, "target", i)
            overlap = o.x - m < t.x + t.w and t.x - m < o.x + o.w and o.y - m < t.y + t.h and t.y - m < o.y + o.h
            if overlap and o.y + o.h > t.y + t.h - m:
                return False
        return True

    def _measure_goal(self, images: Sequence[np.ndarray]) -> None:
        if self.goal_offsets is None:
            self.f_star = self.p2p.measure(images).f_star
            return
        self.f_star = self.target_anchor(self.p2p, images) + np.concatenate(self.goal_offsets)
        self.goal_valid = self._clear(images)

    def start(self, rig: Rig, first: Capture) -> int:
        if self.goal_offsets is None:
            log.warning("no goal image: the goal is a geometric guess; the servo steps toward it and stops goal_unverified, not "
                        "converged (show it the goal: --goal-image, e.g. a demonstration video)")
        self._measure_goal(first.images)
        return len(self.f_star)

    def observe(self, rig: Rig, a: Capture, b: Capture) -> np.ndarray:
        return self.p2p.features(b.images) - self.p2p.features(a.images)

    def desired(self, b: Capture) -> np.ndarray | None:
        if not self.goal_valid and self.goal_offsets is not None:
            self._measure_goal(b.images)
            if self.goal_valid:
                log.info("desired features valid now (target in full view): f* = %s", np.round(self.f_star, 1))
        return self.p2p.measure(b.images, goal=self.f_star).e
