"""Small synthetic demonstration videos: a coloured square carried toward a goal mark.

Real mp4 files written with OpenCV (mp4v), each with a ``demo_XXX.json`` sidecar in the same
shape as the scene generator's (task, fps, size, crop, per-frame progress). Used by tests and by
``eyehand bench train`` when no MuJoCo demos are at hand; not a substitute for them.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def write_square_demos(
    out_dir: str | Path, count: int = 4, frames: int = 40, size: int = 96, seed: int = 0, fps: int = 30
) -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    goal = np.array([0.7 * size, 0.3 * size])
    paths = []
    margin = size // 8
    crop = [margin, margin, size - margin, size - margin]
    for i in range(count):
        # starts vary within a sector, as a demonstrator's starts vary within a region
        ang = np.deg2rad(rng.uniform(100, 190))
        start = goal + np.array([np.cos(ang), np.sin(ang)]) * rng.uniform(0.3, 0.45) * size
        start = np.clip(start, margin + 6, size - margin - 6)
        colour = tuple(int(c) for c in rng.integers(120, 255, 3))
        # half minimum-jerk, half constant speed: human-like, yet moving in most frames
        lin = np.linspace(0.0, 1.0, frames)
        s = 0.5 * (_min_jerk(lin) + lin)
        path = out / f"demo_{i:03d}.mp4"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (size, size))
        if not writer.isOpened():
            raise RuntimeError(f"OpenCV cannot write {path}")
        half = max(2, size // 16)
        progress = []
        d0 = float(np.linalg.norm(start - goal))
        for k in range(frames):
            img = np.full((size, size, 3), 60, np.uint8)
            img[::8, :] = 75  # faint texture so modular differences are not all zero
            gx, gy = goal.astype(int)
            cv2.drawMarker(img, (gx, gy), (0, 0, 255), cv2.MARKER_CROSS, max(6, size // 8), 2)
            pos = start + (goal - start) * s[k] + rng.normal(0, 0.3, 2)
            x, y = pos.astype(int)
            cv2.rectangle(img, (x - half, y - half), (x + half, y + half), colour, -1)
            writer.write(img)
            progress.append(float(np.clip(1.0 - np.linalg.norm(pos - goal) / d0, 0.0, 1.0)))
        writer.release()
        side = {
            "task": "square_to_goal",
            "carrier": "none",
            "camera": "main",
            "fps": fps,
            "size": [size, size],
            "crop": crop,
            "progress": progress,
        }
        path.with_suffix(".json").write_text(json.dumps(side))
        paths.append(path)
    return paths
