"""Checks that a written picture shows something: it decodes, has the size asked for, and is not blank."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def assert_picture(path: Path, min_width: int, min_height: int, min_colours: int = 8) -> np.ndarray:
    """The image at `path` (BGR) after checking it decodes, is at least this large and has at least
    `min_colours` distinct colours (a blank or one-colour canvas fails)."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, f"{path} is not a readable image"
    h, w = img.shape[:2]
    assert w >= min_width and h >= min_height, f"{path} is {w}x{h}, expected at least {min_width}x{min_height}"
    colours = len(np.unique(img.reshape(-1, 3), axis=0))
    assert colours >= min_colours, f"{path} has {colours} colours: blank?"
    return img
