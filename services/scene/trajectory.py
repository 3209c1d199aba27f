"""Human-like demonstration motion (pure numpy): minimum-jerk reaches through a curved via point,
one or two hesitations, small tremor, and a still hold at the end."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Motion:
    """Per-frame reference-point positions (N, 3) and progress along the path in [0, 1]."""

    pos: np.ndarray
    progress: np.ndarray


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk phase 10 s^3 - 15 s^4 + 6 s^5 (zero velocity and acceleration at both ends)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def _tremor(rng: np.random.Generator, n: int, amp: float, fps: float) -> np.ndarray:
    """Low-pass filtered noise, about `amp` metres RMS, dominated by < 3 Hz."""
    raw = rng.normal(size=(n + 30, 3))
    k = max(1, int(fps / 4))
    kernel = np.hanning(2 * k + 1)
    kernel /= kernel.sum()
    smooth = np.stack([np.convolve(raw[:, i], kernel, mode="same") for i in range(3)], axis=1)[15:15 + n]
    return amp * smooth / (smooth.std() + 1e-12)


def human_motion(start: np.ndarray, goal: np.ndarray, rng: np.random.Generator, fps: float = 30.0,
                 max_frames: int = 150) -> Motion:
    """A demonstrator moving a point from `start` to `goal` (60-150 frames at 30 fps)."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    d = goal - start
    dist = float(np.linalg.norm(d))
    # a curved path: one via point pushed sideways and up, as arms move in arcs
    side = np.cross(d, [0.0, 0.0, 1.0])
    side = side / (np.linalg.norm(side) + 1e-12)
    f_via = rng.uniform(0.35, 0.65)
    via = start + f_via * d + side * rng.uniform(-0.25, 0.25) * dist + np.array([0, 0, rng.uniform(0.0, 0.15) * dist])
    n_hes = int(rng.integers(1, 3))
    lead = int(rng.integers(3, 9))
    hold = int(rng.integers(10, 21))
    pauses = [int(rng.integers(4, 11)) for _ in range(n_hes)]
    move = int(np.clip(fps * (1.0 + 7.0 * dist) * rng.uniform(0.85, 1.2), 40, 100))
    move = min(move, max_frames - lead - hold - sum(pauses))
    # waypoints: start -> via -> (a near-goal hesitation if two) -> goal
    points = [start, via]
    if n_hes == 2:
        points.append(goal - d * rng.uniform(0.08, 0.2) + np.array([0, 0, rng.uniform(0.005, 0.02)]))
    points.append(goal)
    seg_len = np.array([np.linalg.norm(points[i + 1] - points[i]) for i in range(len(points) - 1)])
    w = np.sqrt(seg_len)  # short corrective segments take relatively longer, as in people
    seg_frames = np.maximum(8, np.round(move * w / w.sum()).astype(int))
    path, arc = [np.repeat(start[None], lead, 0)], [np.zeros(lead)]
    done = 0.0
    total = float(seg_len.sum())
    for i, nf in enumerate(seg_frames):
        s = min_jerk(np.arange(1, nf + 1) / nf)
        path.append(points[i][None] + s[:, None] * (points[i + 1] - points[i])[None])
        arc.append((done + s * seg_len[i]) / total)
        done += seg_len[i]
        if i < n_hes:  # hesitate at the end of this segment
            path.append(np.repeat(points[i + 1][None], pauses[i], 0))
            arc.append(np.full(pauses[i], done / total))
    path.append(np.repeat(goal[None], hold, 0))
    arc.append(np.ones(hold))
    pos, progress = np.concatenate(path), np.clip(np.concatenate(arc), 0.0, 1.0)
    n = len(pos)
    # tremor: ~1.2 mm while moving, fading to ~0.2 mm in the final hold so the end is still
    fade = np.ones(n)
    fade[-hold:] = np.linspace(1.0, 0.15, hold)
    pos = pos + _tremor(rng, n, 0.0012, fps) * fade[:, None]
    return Motion(pos=pos[:max_frames], progress=progress[:max_frames])
