"""Procedural textures (numpy + OpenCV drawing, no downloads). Each returns HxWx3 uint8 RGB and
is a pure function of its arguments, so the same scene always gets the same pixels."""

from __future__ import annotations

import cv2
import numpy as np


def _smooth_noise(rng: np.random.Generator, h: int, w: int, cells: int) -> np.ndarray:
    """Value noise in [0, 1]: a coarse random grid upsampled smoothly."""
    coarse = rng.random((cells, cells)).astype(np.float32)
    return cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC).clip(0.0, 1.0)


def table(size: int = 512, seed: int = 1) -> np.ndarray:
    """A plain light wooden table top: faint grain, low contrast so it does not distract."""
    rng = np.random.default_rng(seed)
    h = w = size
    grain = _smooth_noise(rng, h, 8, 24)[:, :1] * 0.6 + _smooth_noise(rng, h, w, 64) * 0.4
    base = np.array([0.74, 0.66, 0.55], dtype=np.float32)
    img = base[None, None, :] * (0.93 + 0.09 * grain[..., None])
    return (img.clip(0, 1) * 255).astype(np.uint8)


def circuit_board(size: int = 512, seed: int = 2) -> np.ndarray:
    """A green PCB: tinned traces with 45-degree bends, pads, vias, black chips, silkscreen marks."""
    rng = np.random.default_rng(seed)
    img = np.zeros((size, size, 3), np.uint8)
    img[:] = (22, 92, 46)
    noise = (_smooth_noise(rng, size, size, 32) * 18).astype(np.int16)
    img = (img.astype(np.int16) + noise[..., None] - 9).clip(0, 255).astype(np.uint8)
    trace = (70, 150, 85)
    for _ in range(70):
        x, y = (int(v) for v in rng.integers(0, size, 2))
        pts = [(x, y)]
        for _ in range(int(rng.integers(2, 5))):
            d = int(rng.integers(15, 110))
            dx, dy = [(1, 0), (0, 1), (1, 1), (-1, 1), (-1, 0), (0, -1)][int(rng.integers(0, 6))]
            x, y = x + dx * d, y + dy * d
            pts.append((x, y))
        cv2.polylines(img, [np.array(pts, np.int32)], False, trace, int(rng.integers(2, 5)), cv2.LINE_AA)
        for p in (pts[0], pts[-1]):
            cv2.circle(img, p, int(rng.integers(4, 7)), (200, 200, 190), -1, cv2.LINE_AA)
    for _ in range(7):
        x, y = (int(v) for v in rng.integers(20, size - 80, 2))
        cw, ch = (int(v) for v in rng.integers(30, 75, 2))
        for k in range(3, cw - 3, 7):  # pins
            cv2.rectangle(img, (x + k, y - 5), (x + k + 3, y + ch + 5), (185, 185, 180), -1)
        cv2.rectangle(img, (x, y), (x + cw, y + ch), (25, 25, 28), -1)
        cv2.circle(img, (x + 6, y + 6), 3, (70, 70, 70), -1)
    for _ in range(25):
        x, y = (int(v) for v in rng.integers(0, size, 2))
        cv2.putText(img, f"R{int(rng.integers(1, 99))}", (x, y), cv2.FONT_HERSHEY_PLAIN, 0.8, (225, 230, 225), 1, cv2.LINE_AA)
    return img


def messy(size: int = 512, seed: int = 3) -> np.ndarray:
    """A very messy background: saturated blobs, stripes, scribbles and text in many colours."""
    rng = np.random.default_rng(seed)
    img = (rng.random((8, 8, 3)) * 255).astype(np.uint8)
    img = cv2.resize(img, (size, size), interpolation=cv2.INTER_CUBIC)
    for _ in range(90):
        color = tuple(int(c) for c in rng.integers(0, 256, 3))
        kind = int(rng.integers(0, 4))
        x, y = (int(v) for v in rng.integers(0, size, 2))
        if kind == 0:
            cv2.circle(img, (x, y), int(rng.integers(5, 45)), color, -1, cv2.LINE_AA)
        elif kind == 1:
            x2, y2 = (int(v) for v in rng.integers(0, size, 2))
            cv2.line(img, (x, y), (x2, y2), color, int(rng.integers(2, 12)), cv2.LINE_AA)
        elif kind == 2:
            w, h = (int(v) for v in rng.integers(8, 70, 2))
            cv2.rectangle(img, (x, y), (x + w, y + h), color, -1)
        else:
            cv2.putText(img, "".join(chr(int(c)) for c in rng.integers(65, 91, 4)), (x, y),
                        cv2.FONT_HERSHEY_SIMPLEX, float(rng.uniform(0.5, 1.6)), color, 2, cv2.LINE_AA)
    return img


def paper(size: int = 256, seed: int = 4) -> np.ndarray:
    """A sheet of slightly off-white paper with faint ruled lines."""
    rng = np.random.default_rng(seed)
    img = np.full((size, size, 3), 236, np.uint8)
    img = (img.astype(np.int16) + (_smooth_noise(rng, size, size, 16) * 10).astype(np.int16)[..., None] - 5).astype(np.uint8)
    for y in range(12, size, 16):
        cv2.line(img, (0, y), (size, y), (190, 205, 225), 1)
    return img
