"""Goal-peak negatives: teach that every way out of the goal scores lower.

The ranking objectives only order frames along the demonstrations, all of which approach the
goal and stop there; past the goal the network extrapolates, and its field kept rising there
(the optimum of the learned reward sat 2-11 cm off the goal). Here the last frames of each demo
(the object at its goal) are copied with the object moved a few pixels in a random direction:
``R(displaced -> goal) > 0``, and, graded, a move twice as far scores lower again
(``R(far -> near) > 0``), so the goal is a peak whose slopes point to it. A move also scales the
object about its centre: one camera sees a move along its ray only as a change of size (a block
nearer the camera over the target looks like the goal, larger), and that false optimum of a
single view is what the servo found when the other view's reward was weaker.

The object's pixels: services.reward.preprocess.object_masks under object-centred input, colour_masks
in carrier-hidden whole frames (the reward service finds the object the same way). Where the object was, the
displaced copy shows the focus fill gray, as anything uncovered does under focus and as a hidden
carrier does.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from services.reward.preprocess import FOCUS_FILL, KEPT_MIN_DIFF


def without_object(frames: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
    """Frames (N, C, H, W) uint8 with their object's pixels (masks (N, H, W)) the focus fill, as
    anything uncovered shows under focus: a view without the object."""
    return torch.where(masks[:, None], torch.tensor(FOCUS_FILL, dtype=frames.dtype), frames)


def displace(frames: torch.Tensor, masks: torch.Tensor, offsets: np.ndarray,
             scales: np.ndarray | None = None, behind: np.ndarray | None = None) -> torch.Tensor:
    """Frames (N, C, H, W) uint8 with their object (masks (N, H, W)) moved by offsets (N, 2) = (dy, dx)
    pixels and scaled by `scales` (N,) about its centre; the object's old place turns the focus fill,
    the moved object covers what is there, or, where `behind` (N,) is true, is covered by it: the
    object moved behind the target, as a camera sees it when the block passes beyond the target."""
    # numpy, not torch: a few small operations per frame, where torch's per-call cost dominated
    src, obj = frames.numpy(), masks.numpy()
    out = without_object(frames, masks).numpy()  # a new tensor: written in place below
    for i, (dy, dx) in enumerate(np.asarray(offsets, float)):
        m, frame = obj[i], src[i]
        k = 1.0 if scales is None else float(scales[i])
        if k == 1.0 and float(dy).is_integer() and float(dx).is_integer():
            moved_m, moved = _shift(m, int(dy), int(dx)), _shift(frame, int(dy), int(dx))
        else:
            moved_m, moved = _warp(m, frame, dy, dx, k)
        if behind is not None and behind[i]:
            fill_px = np.abs(out[i].astype(np.int16) - FOCUS_FILL) <= KEPT_MIN_DIFF
            moved_m = moved_m & fill_px.all(0)  # only where nothing else is kept (the target stays in front)
        np.copyto(out[i], moved, where=moved_m[None])
    return torch.from_numpy(out)


def _warp(mask: np.ndarray, frame: np.ndarray, dy: float, dx: float, k: float) -> tuple[np.ndarray, np.ndarray]:
    """The object layer scaled by k about the mask's centroid, then moved by (dy, dx) (nearest pixels)."""
    ys, xs = np.nonzero(mask)
    if not len(ys):
        return mask, frame
    # float32 centroids: the sums of pixel indices are exact in float32, so this is the value torch gave
    cy, cx = (float(np.float32(v.sum()) / np.float32(len(v))) for v in (ys, xs))
    a = np.array([[k, 0, (1 - k) * cx + dx], [0, k, (1 - k) * cy + dy]], np.float32)
    h, w = mask.shape
    warped = cv2.warpAffine(np.ascontiguousarray(frame.transpose(1, 2, 0)), a, (w, h), flags=cv2.INTER_NEAREST)
    wm = cv2.warpAffine(mask.astype(np.uint8), a, (w, h), flags=cv2.INTER_NEAREST) > 0
    if warped.ndim == 2:
        warped = warped[..., None]
    return wm, warped.transpose(2, 0, 1)


def _shift(x: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """x shifted by (dy, dx) on its last two axes, zero-filled (no wrap-around)."""
    out = np.zeros_like(x)
    h, w = x.shape[-2:]
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    out[..., yd, xd] = x[..., ys, xs]
    return out


def sample_moves(n: int, reach_px: float | np.ndarray, max_scale: float, rng: np.random.Generator, min_ratio: float = 2.0):
    """(near, far) moves: offsets (n, 2) in pixels and scales (n,). A random direction and size change;
    the far move reaches up to `reach_px` and scales by up to `max_scale`, the near one is the same
    move shortened by a ratio: 2 (half as far, the square root of the scale), or with min_ratio < 2 a
    ratio drawn from [min_ratio, 2], so the ranking also tells apart places close to each other far
    from the goal, where the servo starts. Along every way out of the goal the far copy lies beyond
    the near one."""
    angle = rng.uniform(0, 2 * np.pi, n)
    r = rng.uniform(0.0, np.maximum(np.asarray(reach_px, float) / 2, 1.0), n)  # reach_px: one, or one per move
    log_k = rng.uniform(-0.5, 0.5, n) * np.log(max_scale)
    unit = np.stack([np.sin(angle), np.cos(angle)], 1)
    tiny = (r < 1.0) & (np.abs(log_k) < 0.03)  # a move of under a pixel is scored against itself: make it 1 px
    r[tiny] = 1.0
    far_r, far_log_k = 2 * r, 2 * log_k
    # drawn only below the default, so a default run keeps the random stream of earlier models
    ratio = rng.uniform(min_ratio, 2.0, n) if min_ratio < 2.0 else np.full(n, 2.0)
    near = np.rint(unit * (far_r / ratio)[:, None])
    far = np.rint(unit * far_r[:, None])
    return (near, np.exp(far_log_k / ratio)), (far, np.exp(far_log_k))


@torch.inference_mode()
def goal_level(model, demos, frames: int) -> np.ndarray:
    """The potential (state input) at the goal: per output, the median over every demo's last
    ``frames`` frames (the demos end at the goal). The runner's R(x -> goal) is measured from it;
    a median, so one demo that stops short does not move it."""
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    try:
        goal = np.concatenate([d.frames[-frames:] for d in demos])
        return np.median(model.potential(torch.from_numpy(goal).to(device)).float().cpu().numpy(), axis=0)
    finally:
        model.train(was_training)
