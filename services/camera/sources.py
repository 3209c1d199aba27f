"""Frame sources, apart from the bus: each yields RGB uint8 (H, W, 3) images."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np


class SourceError(RuntimeError):
    """A camera source cannot deliver frames (missing file, no device, bad spec)."""


def parse_source(text: str) -> tuple[str, str | None]:
    kind, _, arg = text.partition(":")
    if kind == "sim" and not arg:
        return "sim", None
    if kind == "video" and arg:
        return "video", arg
    if kind == "device" and arg.isdigit():
        return "device", arg
    raise SourceError(f"source {text!r} is invalid: use sim, video:PATH or device:N")


class SimRenderer:
    """Renders world-state snapshots with its own MuJoCo model; rebuilt when the scene changes."""

    def __init__(self, camera: str, width: int, height: int, noise_std: float = 0.0, seed: int = 0,
                 hide_carrier: bool = False, hide_scene: bool = False):
        os.environ.setdefault("MUJOCO_GL", "egl")
        self.camera, self.width, self.height = camera, width, height
        self.hide_carrier, self.hide_scene = hide_carrier, hide_scene
        self.noise_std = noise_std
        self.rng = np.random.default_rng(seed)
        self._renderer = None
        self._scene_key: tuple | None = None

    def render(self, snapshot: dict) -> np.ndarray:
        from services.scene import Renderer

        key = tuple(sorted(snapshot["spec"].items(), key=lambda kv: kv[0]))
        if key != self._scene_key:
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = Renderer(snapshot["spec"], width=self.width, height=self.height)
            self._scene_key = key
        img = self._renderer.render(snapshot, camera=self.camera, hide_carrier=self.hide_carrier,
                                    hide_scene=self.hide_scene)
        if self.noise_std > 0:
            noisy = img.astype(np.float32) + self.rng.normal(0, self.noise_std, img.shape).astype(np.float32)
            img = np.clip(noisy, 0, 255).astype(np.uint8)
        return img

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()


class VideoSource:
    """Plays a video file (or loops it), RGB."""

    def __init__(self, path: str, loop: bool = False):
        if not Path(path).is_file():
            raise SourceError(f"video file {path} does not exist")
        self.cap = cv2.VideoCapture(path)
        if not self.cap.isOpened():
            raise SourceError(f"video file {path} cannot be opened by OpenCV")
        self.fps = self.cap.get(cv2.CAP_PROP_FPS) or 30.0
        self.loop = loop

    def read(self) -> np.ndarray | None:
        ok, bgr = self.cap.read()
        if not ok and self.loop:
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, bgr = self.cap.read()
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if ok else None

    def close(self) -> None:
        self.cap.release()


class DeviceSource(VideoSource):
    """A webcam through OpenCV (untestable here: no camera on CI machines)."""

    def __init__(self, index: int, width: int, height: int):
        self.cap = cv2.VideoCapture(index)
        if not self.cap.isOpened():
            raise SourceError(f"camera device {index} cannot be opened (is a webcam attached? /dev/video{index})")
        self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self.fps = self.cap.get(cv2.CAP_PROP_FPS) or 30.0
        self.loop = False
