"""Offline diagnostics of a task function on (held-out) demonstrations.

These are diagnostics, not a quality measure: offline figures were found not to predict
closed-loop success (docs/architecture.md, "Known pitfalls"). Reported per set of demos:

rank_share          share of gap-k transitions with R+ > R- (R = mean of the reward vector)
rank_share_moving   the same on transitions whose true progress grows (sidecar only): leaves
                    out the still start, hesitations and the still end, where no order exists
step_rank[s]        the same for forward steps of s = 1, 2, 4, 8 frames
graded_in_order     share of anchors t with R(t->t+1) < R(t->t+2) < R(t->t+4) < R(t->t+8)
kendall_direct      Kendall's tau-b between the reward-to-go R(s_t -> s_last) and the remaining
                    progress 1 - p_t (sidecar progress, else frame index); +1 is perfect
kendall_cumulative  the same with reward-to-go as the sum of 1-frame rewards from t to the end
saturation          share of reward components with |R| > 0.99 on gap-k transitions
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from services.reward.model import TaskFunction
from tools.train.dataset import Demo

STEPS = (1, 2, 4, 8)
MOVING = 0.005
"""Progress gain over a gap-k pair above which the pair counts as a move toward the goal."""


def kendall_tau_b(x: np.ndarray, y: np.ndarray) -> float:
    """Kendall's tau-b (tie-corrected); NaN when either side is constant or n < 2."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    n = len(x)
    if n < 2:
        return float("nan")
    iu = np.triu_indices(n, 1)
    sx = np.sign(x[:, None] - x[None, :])[iu]
    sy = np.sign(y[:, None] - y[None, :])[iu]
    n_x = np.count_nonzero(sx)
    n_y = np.count_nonzero(sy)
    if n_x == 0 or n_y == 0:
        return float("nan")
    return float(np.sum(sx * sy) / np.sqrt(float(n_x) * float(n_y)))


@torch.inference_mode()
def reward_vectors(
    model: TaskFunction, frames: torch.Tensor, ia: np.ndarray, ib: np.ndarray, batch: int = 256
) -> np.ndarray:
    """R(frames[ia] -> frames[ib]) as (n, d) float32."""
    out = []
    dev = next(model.parameters()).device
    for i in range(0, len(ia), batch):
        a = frames[torch.as_tensor(ia[i : i + batch])]
        b = frames[torch.as_tensor(ib[i : i + batch])]
        out.append(model.pair(a.to(dev), b.to(dev)).float().cpu().numpy())
    if not out:
        return np.zeros((0, model.d), np.float32)
    return np.concatenate(out)


@torch.inference_mode()
def _pair_scorer(model: TaskFunction, frames: torch.Tensor, batch: int = 256):
    """``score(ia, ib)`` -> R(frames[ia] -> frames[ib]) (n, d). A state-input model scores each frame once,
    R(a -> b) = tanh(g(b) - g(a)) from the potentials: every pair of a demo for the price of its frames,
    where scoring each pair ran the network over both of its frames (this check took longer than an
    epoch of training)."""
    if model.input != "state":
        return lambda ia, ib: reward_vectors(model, frames, ia, ib, batch)
    dev = next(model.parameters()).device
    pot = [model.potential(frames[i : i + batch].to(dev)).float().cpu().numpy() for i in range(0, len(frames), batch)]
    pot = np.concatenate(pot) if pot else np.zeros((0, model.d), np.float32)
    return lambda ia, ib: np.tanh(pot[np.asarray(ib, np.int64)] - pot[np.asarray(ia, np.int64)])


def demo_metrics(
    model: TaskFunction, demo: Demo, gap: int, steps: Sequence[int] = STEPS, full: bool = True
) -> dict:
    score = _pair_scorer(model, torch.from_numpy(demo.frames))
    n = len(demo)
    out: dict = {"name": demo.name, "frames": n}
    t = np.arange(max(n - gap, 0))
    if len(t):
        fwd = score(t, t + gap)
        bwd = score(t + gap, t)
        good = fwd.mean(1) > bwd.mean(1)
        out["rank_hits"] = int(np.sum(good))
        out["rank_n"] = len(t)
        if demo.has_truth:
            moving = demo.progress[t + gap] - demo.progress[t] > MOVING
            out["moving_hits"] = int(np.sum(good & moving))
            out["moving_n"] = int(np.sum(moving))
        comps = np.concatenate([fwd, bwd]).ravel()
        out["sat_hits"] = int(np.sum(np.abs(comps) > 0.99))
        out["sat_n"] = comps.size
        out["mean_abs_reward"] = float(np.mean(np.abs(fwd.mean(1))))
    if not full:
        return out
    step_fwd: dict[int, np.ndarray] = {}
    for s in steps:
        ts = np.arange(max(n - s, 0))
        if not len(ts):
            continue
        f = score(ts, ts + s).mean(1)
        b = score(ts + s, ts).mean(1)
        step_fwd[s] = f
        out[f"step{s}_hits"] = int(np.sum(f > b))
        out[f"step{s}_n"] = len(ts)
    if steps and all(s in step_fwd for s in steps):
        m = len(step_fwd[max(steps)])
        stacked = np.stack([step_fwd[s][:m] for s in steps])
        out["graded_hits"] = int(np.sum(np.all(np.diff(stacked, axis=0) > 0, axis=0)))
        out["graded_n"] = m
    if n >= 3:
        ta = np.arange(n - 1)
        rtg = score(ta, np.full_like(ta, n - 1)).mean(1)
        remaining = 1.0 - demo.progress[: n - 1]
        out["kendall_direct"] = kendall_tau_b(rtg, remaining)
        if 1 in step_fwd:
            cum = np.cumsum(step_fwd[1][::-1])[::-1]
            out["kendall_cumulative"] = kendall_tau_b(cum, remaining)
    return out


def _share(rows: list[dict], key: str) -> float | None:
    hits = sum(r.get(f"{key}_hits", 0) for r in rows)
    n = sum(r.get(f"{key}_n", 0) for r in rows)
    return hits / n if n else None


def _mean(rows: list[dict], key: str) -> float | None:
    vals = [r[key] for r in rows if key in r and np.isfinite(r[key])]
    return float(np.mean(vals)) if vals else None


def evaluate(
    model: TaskFunction, demos: Sequence[Demo], gap: int, steps: Sequence[int] = STEPS, full: bool = True
) -> dict:
    """Diagnostics pooled over demos (shares weighted by transitions, taus averaged per demo).

    full=False computes only rank_share and saturation (cheap enough for every epoch)."""
    was_training = model.training
    model.eval()
    try:
        rows = [demo_metrics(model, d, gap, steps, full) for d in demos]
    finally:
        model.train(was_training)
    return {
        "demos": len(rows),
        "gap": gap,
        "rank_share": _share(rows, "rank"),
        "rank_share_moving": _share(rows, "moving"),
        "step_rank": {str(s): _share(rows, f"step{s}") for s in steps},
        "graded_in_order": _share(rows, "graded"),
        "kendall_direct": _mean(rows, "kendall_direct"),
        "kendall_cumulative": _mean(rows, "kendall_cumulative"),
        "saturation": _share(rows, "sat"),
        "mean_abs_reward": _mean(rows, "mean_abs_reward"),
        "truth": "sidecar progress" if demos and all(d.has_truth for d in demos) else "frame index",
        "per_demo": [
            {k: v for k, v in r.items() if not k.endswith(("_hits", "_n"))} | {
                "rank_share": (r["rank_hits"] / r["rank_n"]) if r.get("rank_n") else None
            }
            for r in rows
        ],
    }


def format_metrics(m: dict) -> str:
    def f(v):
        return "-" if v is None else f"{v:.3f}"

    steps = " ".join(f"{s}:{f(v)}" for s, v in m["step_rank"].items())
    return (
        f"ranking R+>R- {f(m['rank_share'])} (moving {f(m['rank_share_moving'])}) | steps {steps} | graded {f(m['graded_in_order'])} | "
        f"kendall direct {f(m['kendall_direct'])} cumulative {f(m['kendall_cumulative'])} "
        f"({m['truth']}) | saturation {f(m['saturation'])} | on {m['demos']} demos"
    )
