"""InMaxEnt IRL training of the task function (Algorithm 1), faithful and improved variants.

(Longer than most files: the settings, the sample pool, the augmentations and the loop share one
set of settings and one pool, and read as one algorithm; the objectives, the goal peak, the field
check and the metrics live in their own modules.)

``train(demo_paths, out_path, settings) -> TrainResult``. Samples are pairs of prepared frames
(t, t+k) of the training demos; the state change ds+ = (s[t+k] - s[t]) mod 256 is formed per
minibatch from a single uint8 frame tensor (ds- is its negation mod 256), so memory holds each
frame once whatever the gaps. Adam, shuffled minibatches, optional time budget.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Literal

import cv2
import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from tqdm import tqdm

from services.reward.model import (
    TaskFunction,
    load_model,
    negate_change,
    read_metadata,
    resolve_device,
    save_model,
)
from services.reward.preprocess import (
    FOCUS_FILL,
    PreprocessSettings,
    colour_masks,
    kept_pixels,
    moving_masks,
    object_masks,
)
from tools.train import goal_peak
from tools.train import objectives as obj
from tools.train.curves import plot_learning_curve
from tools.train.dataset import (
    Demo,
    DemoError,
    content_hash,
    default_cache_dir,
    find_demos,
    load_cached,
    load_demo,
    object_colour,
    resolve_carrier_hidden,
    resolve_crop,
    resolve_erase,
    resolve_erase_size,
    resolve_focus,
    resolve_goal_reach,
    resolve_scene_hidden,
    resolve_task,
)
from tools.train.metrics import evaluate, format_metrics


class TrainError(ValueError):
    """Training cannot start or resume: bad settings, too few samples, incompatible model."""


class TrainSettings(BaseModel):
    """Everything that decides a training run. Defaults are the variant that works (docs/architecture.md, "Known pitfalls")."""

    model_config = ConfigDict(extra="forbid")

    task: str | None = None  # None: the demo sidecars' task
    d: int = Field(3, description="task DOF: length of the reward vector")
    size: int = 112
    """Network input side in pixels (of the workspace crop)."""
    colour: Literal["gray", "rgb"] = "rgb"
    crop: bool = True
    """Use the fixed workspace crop from the demo sidecars (or crop_box) when there is one."""
    crop_box: tuple[int, int, int, int] | None = None
    focus: str | None = None
    """Object-centred input (PreprocessSettings.focus): 'off', 'auto' (the object and target
    colours the demo sidecars name) or '#rrggbb,#rrggbb'. None: auto where the sidecars name two
    saturated colours, else off (dataset.resolve_focus)."""
    gap: int = 2
    input: Literal["change", "state"] | None = None
    """change: the paper's T(ds) of the state change; state: T(a, b) = g(b) - g(a), g seeing whole
    frames, so the static target is in the input (services/reward/model.py). None: state for the
    ranking objective (measured better in the loop), change for the paper objective (its network)."""
    head: Literal["flat", "keypoints"] = "flat"
    """What the network's last layers read: the flattened feature map (the paper's), or each map's
    soft-argmax position and mass (services/reward/model.py, SpatialSoftArgmax)."""
    objective: Literal["paper", "ranking"] = "ranking"
    antisymmetric: bool | None = None
    """None: on for ranking, off for the paper objective (the paper's network)."""
    progress: bool = True
    """Temporal progress ranking (ranking objective only)."""
    progress_gaps: tuple[int, ...] = (1, 2)
    """Step sizes as multiples of gap, increasing; R(t->t+k*m) must grow with m."""
    progress_weight: float = 1.0
    cross_demo: float = Field(0.5, ge=0, le=1)
    """State input: also rank frames of different demos, the one at least this much further
    through its demo above (0: off). Ties the demos' potentials together at the shared goal."""
    sigma0_sq: float = 0.16
    confidence: float | None = None
    """If set, sigma0^2 is derived from this confidence level (see objectives.sigma0_sq_from_confidence)."""
    tau: float = 0.2
    epochs: int | None = None
    """Epochs over all samples per task function. None: DEFAULT_EPOCHS for one task function, and the
    same epochs shared among an ensemble's members (4 each for two), so an ensemble trains in about
    one model's time."""
    batch_size: int = 32
    regulariser_share: float = Field(1.0, gt=0, le=1)
    """The goal peak, the away negatives and the cross-demo pairs each draw this share of a minibatch's
    size in samples (each term's mean weight is kept): they are most of the frames the network runs
    on per minibatch, so a share under 1 trains faster on fewer regulariser draws."""
    lr: float = 1e-3
    weight_decay: float | None = None
    """Adam's L2 term; None: 1e-3 for the change input, 0 for the state input (there the scored
    difference g(b) - g(a) starts tiny, and Adam's normalised L2 step then outweighs the loss
    gradient and drives the network to a constant: training measured flat at chance)."""
    dropout: float = 0.3
    noise_floor: int = Field(0, ge=0, le=32, description="changes of at most this many grey levels are dropped "
                             "(codec noise of the demo videos; live frames are raw); 4 matches mp4v")
    """Dropout before the last layer (training only)."""
    erase: int | None = Field(None, ge=0, le=8)
    """Augmentation: this many boxes per sample, the same in both frames (0: off); under focus, gray
    occluders on the object or target, else random single-colour boxes. None: 2 for object-centred
    bare-hand demos, 4 for carrier-hidden ones, else 0 (dataset.resolve_erase)."""
    erase_independent: bool = True
    """Occluders drawn for each frame of a pair on its own (see _with_erasing), else alike in both."""
    erase_size: float | None = Field(None, gt=0, le=1)
    """Largest occluder side as a share of the input side. None: 0.35 for carrier-hidden demos
    (dataset.resolve_erase_size), else a tenth for gray occluders (a finger
    over the object), a quarter for coloured boxes (see _with_erasing)."""
    goal_peak: float = Field(1.0, ge=0)
    """Weight of the goal-peak negatives (tools.train.goal_peak; object-centred RGB input only; 0: off):
    the last frames of each demo with the object moved out of its goal score lower."""
    goal_frames: int = Field(3, ge=1, le=30)
    """How many of each demo's last frames show the object at its goal (demos end there)."""
    goal_reach: float | None = Field(None, gt=0, le=1.0)
    """Goal-peak displacements reach this share of the input side (near: up to half of it, far: twice near);
    past about a half, far copies carry the object out of the input, ranked below the nearer copy still
    in it. None: 0.35, or 0.5 for carrier-hidden demos (dataset.resolve_goal_reach)."""
    goal_reach_far: float | None = Field(None, gt=0, le=1.0)
    """Half the goal-peak samples (drawn per sample) reach this share instead of `goal_reach`: one task
    function trained on both reaches, where an ensemble trains a whole model per reach. None: off."""
    ensemble: tuple[Annotated[float, Field(gt=0, le=1.0)], ...] | None = Field(None, max_length=4)
    """Train one member per goal reach listed here (each a training run, else alike) and write them
    as one ensemble file, served as their mean (services.reward.model.EnsembleRunner). None (the
    default): two members, `goal_reach` and FAR_REACH, wherever the goal peak applies (else one task
    function). Measured through the services, a single model's loop depends on which of its random
    streams training drew; two members of different reaches averaged beat either alone
    (reports/archive/services15). Empty (--ensemble off): a single task function with `goal_reach`; one
    value: a single one with that reach. Where the goal peak does not apply the reach changes
    nothing and one task function is trained."""
    goal_scale: float = Field(1.4, ge=1.0, le=2.0)
    """Goal-peak moves also scale the object by up to this factor (far moves; near: its square root)."""
    goal_behind: float = Field(0.0, ge=0, le=1)
    """Share of goal-peak copies drawn behind the target (the target covers them) and smaller, as a
    block beyond the target looks (0: off). Every copy otherwise covers the target, and the occluders
    teach that a covered object counts: a block sunk behind the target with its top peeking out
    scored as the goal, and the servo stopped there, 2-4 cm beyond it."""
    goal_gone: float = Field(0.0, ge=0)
    """Weight of goal frames with the object taken out (its pixels the focus fill) ranked below every
    displaced copy (0: off): an object outside a camera's input is not the goal. Without it the
    robot drove the object out of a view's crop, whose potential there came near the goal's."""
    away: float = Field(1.0, ge=0)
    """Weight of the away negatives (object-centred input with the goal peak, else off; 0: off): any demo
    frame with its object moved further from where that demo's object ends (in the image, straight away
    from it) scores lower than the frame as it is, so every way out scores lower along the whole demo,
    not only at the goal (the goal peak's copies all start at the goal). Without them, far from the goal
    the learned field pointed away on 1-3 of 10 seeded starts, in both views (the field check's
    ``toward``). With focus colours on screw_driver they hurt, where the gray shaft is not in the input;
    with its scene hidden they help (reports/archive/services18)."""
    away_reach: float = Field(0.2, gt=0, le=1.0)
    """Away moves are up to this share of the input side long."""
    away_gone: float = Field(1.0, ge=0)
    """Weight of the away frames with their object taken out (its pixels the focus fill) ranked below
    the frame itself (0: off; needs the away negatives). Without it a view without the object scored
    above the far demo frames, so from far starts the servo climbed the reward by driving the object
    out of a view (reports/archive/services17)."""
    goal_ratio: float = Field(2.0, gt=1.0, le=2.0)
    """A goal-peak far move is this many times the near one's length at least (drawn up to 2; 2: exactly
    twice): under 2 the ranking also orders places close to each other far out (tools.train.goal_peak)."""
    shift: int = 4
    """Augmentation: shift each state change by up to this many input pixels (same shift for a
    sample's ds+ and its progress steps; the goal stays almost in place, so keep it small)."""
    seed: int = 0
    time_budget: float | None = 150.0
    """Seconds of optimisation after which training stops at the end of a minibatch (None: no
    limit). The default keeps a default run on 11 demos under 3 minutes on 2 busy CPU cores."""
    holdout: int = 2
    """Demos held out for diagnostics (chosen by seed); 0 trains on all and evaluates on them."""
    eval_demos: list[str] = Field(default_factory=list)
    """Explicit held-out demos (then holdout is ignored)."""
    cache_dir: Path | None = None
    device: str = "auto"
    threads: int | None = None
    resume: Path | None = None
    progress_bar: bool = True
    eval_every: int = 1
    """Held-out ranking share every this many epochs (0: only at the end)."""
    probe: bool = True
    """After training, the robot probe (tools.train.probe) when services.scene knows the task."""
    probe_starts: int = 5
    field: bool = True
    """After training, the field check (tools.train.field) on this model's camera when services.scene
    knows the task and the camera."""

    @field_validator("d")
    @classmethod
    def _d(cls, v: int) -> int:
        if not 1 <= v <= 64:
            raise ValueError(f"d {v} is out of range: use 1..64")
        return v

    @field_validator("size")
    @classmethod
    def _size(cls, v: int) -> int:
        if not 16 <= v <= 512:
            raise ValueError(f"size {v} is out of range: use 16..512 pixels")
        return v

    @field_validator("gap")
    @classmethod
    def _gap(cls, v: int) -> int:
        if not 1 <= v <= 64:
            raise ValueError(f"gap {v} is out of range: use 1..64 frames")
        return v

    @field_validator("progress_gaps")
    @classmethod
    def _pgaps(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if len(v) < 1 or v[0] != 1 or any(b <= a for a, b in zip(v, v[1:], strict=False)):
            raise ValueError(f"progress_gaps {v} are invalid: need strictly increasing multiples starting at 1")
        return v

    @field_validator("sigma0_sq")
    @classmethod
    def _sigma(cls, v: float) -> float:
        if not 1e-3 <= v <= 100:
            raise ValueError(f"sigma0_sq {v} is out of range: use 0.001..100")
        return v

    @field_validator("tau", "lr")
    @classmethod
    def _positive(cls, v: float) -> float:
        if not v > 0:
            raise ValueError(f"value {v} must be > 0")
        return v

    @field_validator("epochs")
    @classmethod
    def _epochs(cls, v: int | None) -> int | None:
        if v is not None and not 1 <= v <= 100000:
            raise ValueError(f"epochs {v} is out of range: use 1..100000")
        return v

    @field_validator("batch_size")
    @classmethod
    def _batch(cls, v: int) -> int:
        if not 1 <= v <= 4096:
            raise ValueError(f"batch_size {v} is out of range: use 1..4096")
        return v

    @field_validator("holdout")
    @classmethod
    def _holdout(cls, v: int) -> int:
        if v < 0:
            raise ValueError(f"holdout {v} must be >= 0")
        return v

    @model_validator(mode="after")
    def _confidence(self) -> TrainSettings:
        if self.confidence is not None:
            self.sigma0_sq = obj.sigma0_sq_from_confidence(self.confidence)
        return self

    @property
    def input_kind(self) -> str:
        if self.input is not None:
            return self.input
        return "change" if self.objective == "paper" else "state"

    @property
    def effective_weight_decay(self) -> float:
        if self.weight_decay is not None:
            return self.weight_decay
        return 0.0 if self.input_kind == "state" else 1e-3

    @property
    def use_antisymmetric(self) -> bool:
        return self.objective == "ranking" if self.antisymmetric is None else self.antisymmetric

    @property
    def use_progress(self) -> bool:
        return self.progress and self.objective == "ranking"


@dataclass
class TrainResult:
    model_path: Path
    sidecar_path: Path
    curve_path: Path
    metrics: dict
    history: list[dict]
    epochs: int
    time_s: float
    train_s: float
    samples_per_s: float
    samples: int
    final_cost: float
    notes: list[str] = field(default_factory=list)


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


class _Pool:
    """All training frames in one uint8 tensor plus anchor indices per gap."""

    def __init__(self, demos: list[Demo], gap: int, gaps: tuple[int, ...], need_back: bool, focus: bool = False):
        self.focus = focus
        """Frames are object-centred (PreprocessSettings.focus): erasing then occludes (see _with_erasing)."""
        self.frames = torch.from_numpy(np.concatenate([d.frames for d in demos]))
        starts, lengths = [], []
        off = 0
        for d in demos:
            starts.append(off)
            lengths.append(len(d))
            off += len(d)
        anchors, max_fwd, back_ok = [], [], []
        for s, n in zip(starts, lengths, strict=True):
            t = np.arange(n - gap)
            anchors.append(s + t)
            max_fwd.append(n - 1 - t)  # how far forward each anchor may look
            back_ok.append(t >= gap)
        self.anchors = np.concatenate(anchors) if anchors else np.zeros(0, np.int64)
        self.max_fwd = np.concatenate(max_fwd) if max_fwd else np.zeros(0, np.int64)
        self.back_ok = np.concatenate(back_ok) if back_ok else np.zeros(0, bool)
        self.gap = gap
        self.gaps = gaps
        self.need_back = need_back
        self.goal_idx = np.zeros(0, np.int64)
        """The demos' last frames, the object at its goal (set_goal_frames; empty: no goal peak)."""
        self.goal_masks: torch.Tensor | None = None
        self.away_idx = np.zeros(0, np.int64)
        """Frames the away negatives move (set_away_frames; empty: off), with their unit directions
        (dy, dx) away from where their demo's object ends, and their object masks."""
        self.away_dir = np.zeros((0, 2))
        self.away_masks: torch.Tensor | None = None
        # Per frame: which demo, and how far through it (frame index scaled to [0, 1]: what any
        # video has, no ground truth needed), for ranking frames of different demos.
        self.demo_of = np.concatenate([np.full(n, i) for i, n in enumerate(lengths)]) if lengths else np.zeros(0, int)
        self.time_frac = np.concatenate([np.arange(n) / max(n - 1, 1) for n in lengths]) if lengths else np.zeros(0)

    def cross_pairs(self, n: int, margin: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Up to n frame pairs (earlier, later) from different demos, the later one at least
        `margin` further through its demo. All demos end at the same goal, so a frame near the end
        of one demo is nearer the goal than a frame early in another (with starts 8-17 cm out and
        margin 0.5, whenever the earlier frame is past the first ~6% of its path)."""
        i = rng.integers(0, len(self.frames), 4 * n)
        j = rng.integers(0, len(self.frames), 4 * n)
        ok = (self.demo_of[i] != self.demo_of[j]) & (np.abs(self.time_frac[i] - self.time_frac[j]) >= margin)
        i, j = i[ok][:n], j[ok][:n]
        later = self.time_frac[i] > self.time_frac[j]
        return np.where(later, j, i), np.where(later, i, j)

    def set_goal_frames(self, demos: list[Demo], last: int, masks_of) -> None:
        """The last `last` frames of every demo (the object at its goal) and their object masks
        (``masks_of(indices)``: (n, H, W) bool of those pool frames, see _object_masks)."""
        ends = np.cumsum([len(d) for d in demos])
        self.goal_idx = np.concatenate([np.arange(max(e - last, e - len(d)), e) for e, d in zip(ends, demos, strict=True)])
        self.goal_masks = torch.from_numpy(masks_of(self.goal_idx))

    def set_away_frames(self, masks: np.ndarray, min_px: int = 8) -> None:
        """Every object-centred frame's object mask (`masks`, (N, H, W) bool: preprocess.object_masks or
        moving_masks of the pool's frames) and centroid, and where each demo's object ends (the mean
        centroid of its goal frames; set_goal_frames first). Frames whose object is under `min_px`
        pixels, or within 2 px of its end, or touching the target, are not moved."""
        count = masks.sum((1, 2))
        ys, xs = np.indices(masks.shape[1:])
        with np.errstate(invalid="ignore", divide="ignore"):
            centroid = np.stack([(masks * ys).sum((1, 2)) / count, (masks * xs).sum((1, 2)) / count], 1)
        goal_demo = self.demo_of[self.goal_idx]
        ends = np.full((int(self.demo_of.max()) + 1 if len(self.demo_of) else 0, 2), np.nan)
        for d in np.unique(goal_demo):
            at = self.goal_idx[goal_demo == d]
            at = at[count[at] >= min_px]
            if len(at):
                ends[d] = centroid[at].mean(0)
        out = centroid - ends[self.demo_of]
        dist = np.linalg.norm(out, axis=1)
        # Where the object touches the target, the moved copy would show a notch in the target where
        # the object was, and the network could rank that notch instead of the distance.
        kept = kept_pixels(self.frames.numpy())
        near = np.stack([cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0 for m in masks])
        touching = (near & kept & ~masks).any((1, 2))
        ok = (count >= min_px) & np.isfinite(dist) & (dist > 2.0) & ~touching
        self.away_idx = np.flatnonzero(ok)
        self.away_dir = out[ok] / dist[ok, None]
        self.away_masks = torch.from_numpy(masks[ok])

    def __len__(self) -> int:
        return len(self.anchors)

    def pair(self, a: np.ndarray, b: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        return self.frames[torch.as_tensor(a)], self.frames[torch.as_tensor(b)]


def _shifter(n: int, max_shift: int, rng: np.random.Generator):
    """A function that rolls a batch of frame pairs by per-sample random offsets (or identity);
    both frames of a pair move together, so their state change moves with them."""
    if max_shift <= 0:
        return lambda pair, sel=None: pair
    offs = rng.integers(-max_shift, max_shift + 1, size=(n, 2))

    def roll(x: torch.Tensor, o: np.ndarray) -> torch.Tensor:
        return torch.stack([torch.roll(x[i], (int(dy), int(dx)), dims=(1, 2)) for i, (dy, dx) in enumerate(o)])

    def shift(pair: tuple[torch.Tensor, torch.Tensor], sel: np.ndarray | None = None):
        o = offs if sel is None else offs[sel]
        return roll(pair[0], o), roll(pair[1], o)

    return shift


def _with_erasing(shift, n: int, boxes: int, rng: np.random.Generator, occlude: bool = False,
                  independent: bool = False, size_share: float | None = None):
    """Augmentation after `shift`: `boxes` rectangles per sample (sides up to a quarter of the image)
    painted one random colour, the same in both frames of a pair, so the change they score is kept
    while whatever the boxes cover (a hand, a forearm, an arm link) cannot be relied on.

    occlude (object-centred input): smaller boxes (sides up to a tenth) in the focus fill gray,
    each centred on a kept pixel, i.e. on the object or the target: under focus a carrier is such
    a gray patch, and the robot's fingers cover other parts of the object than a hand does.

    independent: each frame of a pair gets boxes of its own. With the state input a frame is
    scored on its own (g(b) - g(a)), and the servo compares frames whose carrier covers different
    parts of the object and target (the robot's fingers straddle the block at the goal, not before
    it): boxes alike in both frames never teach that g ignores what covers them.

    size_share: the largest side as a share of the image side, instead of a tenth (occlude) or a
    quarter (coloured boxes): a hidden robot arm covers far more than a finger."""
    plan = rng.random((n, boxes, 7))
    plan_b = rng.random((n, boxes, 7)) if independent else plan
    share = size_share or (0.1 if occlude else 0.25)

    def paint(x: torch.Tensor, p: np.ndarray, kept_of: torch.Tensor) -> None:
        # numpy views of the tensors: a box is one slice assignment, which numpy does in a fraction of
        # torch's per-call time (two boxes per frame, a dozen frame sets per batch)
        xn, size = x.numpy(), x.shape[-1]
        if occlude:
            # every sample's kept pixels in one pass, in the row-major order torch.nonzero gives per sample
            # (flat indices: np.nonzero of a 3-d mask is several times slower)
            flat = np.flatnonzero((kept_of.numpy() != FOCUS_FILL).any(1))
            at, ys, xs = np.unravel_index(flat, (len(xn), *xn.shape[2:]))
            count = np.bincount(at, minlength=len(xn))
            first = np.concatenate([[0], np.cumsum(count)[:-1]])
        for i in range(len(xn)):
            for x0, y0, w, h, r, g, bl in p[i]:
                w, h = 1 + int(w * size * share), 1 + int(h * size * share)
                if occlude:
                    if not count[i]:
                        break
                    k = first[i] + int(r * count[i])
                    cy, cx = int(ys[k]), int(xs[k])
                    x0, y0 = max(0, cx - w // 2), max(0, cy - h // 2)
                    colour = FOCUS_FILL
                else:
                    x0, y0 = int(x0 * (size - w)), int(y0 * (size - h))
                    colour = (np.array([r, g, bl][: xn.shape[1]], np.float32) * np.float32(255)).astype(np.uint8)[:, None, None]
                xn[i, :, y0:y0 + h, x0:x0 + w] = colour

    def erase(pair, sel=None):
        a, b = (t.clone() for t in shift(pair, sel))
        pa = plan if sel is None else plan[sel]
        pb = plan_b if sel is None else plan_b[sel]
        # each sample's kept pixels are read before its boxes are painted, so no copies are needed;
        # alike boxes are centred on b's kept pixels in both frames (a is painted first)
        paint(a, pa, a if independent else b)
        paint(b, pb, b)
        return a, b

    return erase


def _augmenter(n: int, s: TrainSettings, pool: _Pool, rng: np.random.Generator):
    """The augmentation of n samples: `shift`, then the occluders of `s.erase` (both pairs of a sample alike)."""
    shift = _shifter(n, s.shift, rng)
    if s.erase:
        shift = _with_erasing(shift, n, s.erase, rng, occlude=pool.focus, independent=s.erase_independent,
                              size_share=s.erase_size)
    return shift


def _score(model: TaskFunction, pair: tuple[torch.Tensor, torch.Tensor], device, known=None):
    """(scalar rewards R(a -> b) of a batch of frame pairs, [h(a), h(b)] of a state-input model, else None).

    ``known``: (frames, h) embedded earlier in the batch. Where the pair's a or b frames equal them
    (augmented alike: an anchor in its forward and progress pairs, an away frame beside its moved
    and its emptied copy), their h is reused: the network runs over each such frame once."""
    if model.input != "state":
        return model.pair(pair[0].to(device), pair[1].to(device)).mean(1), None
    hs = [None, None]
    if known is not None:
        for k in (0, 1):
            if pair[k].shape == known[0].shape and torch.equal(pair[k], known[0]):
                hs[k] = known[1]
    todo = [k for k in (0, 1) if hs[k] is None]
    if todo:
        fresh = model.hidden_of(torch.cat([pair[k] for k in todo]).to(device))
        for k, h in zip(todo, fresh.split(len(pair[0])), strict=True):
            hs[k] = h
    return model.from_hidden(hs[0], hs[1]).mean(1), hs


def _batch_loss(model: TaskFunction, pool: _Pool, idx: np.ndarray, s: TrainSettings, device, rng=None):
    """(loss to minimise, reported cost, number of correctly ranked pairs) for one minibatch."""
    a = pool.anchors[idx]
    rng = rng or np.random.default_rng()
    shift = _augmenter(len(idx), s, pool, rng)
    fwd = shift(pool.pair(a, a + pool.gap))
    r_pos, h_fwd = _score(model, fwd, device)
    r_neg = -r_pos if model.exactly_antisymmetric else model(negate_change(fwd[1] - fwd[0]).to(device)).mean(1)
    d = r_pos - r_neg
    hits = int((d > 0).sum())
    if s.objective == "paper":
        ll = obj.paper_ll(r_pos, r_neg, s.sigma0_sq)
        return -ll.mean(), float(ll.mean().detach()), hits
    loss = obj.ranking_loss(d, s.tau).mean()
    if s.use_progress and len(s.progress_gaps) > 1:
        ok = pool.max_fwd[idx] >= pool.gap * s.progress_gaps[-1]
        if pool.need_back:
            ok &= pool.back_ok[idx]
        if ok.any():
            ok_idx = np.flatnonzero(ok)
            sel = torch.as_tensor(ok_idx, device=device)
            aa = a[ok]
            steps = [r_pos[sel]]
            anchors = None if h_fwd is None else (fwd[0][torch.as_tensor(ok_idx)], h_fwd[0][sel])
            for m in s.progress_gaps[1:]:
                steps.append(_score(model, shift(pool.pair(aa, aa + pool.gap * m), ok), device, anchors)[0])
            if pool.need_back:
                r_back = _score(model, shift(pool.pair(aa, aa - pool.gap), ok), device, anchors)[0]
            else:
                # antisymmetric: R(t -> t-k) = -R(t-k -> t), another anchor's forward step;
                # reuse this anchor's own step so no extra pass is needed.
                r_back = -steps[0]
            p = obj.progress_loss(steps, r_back, s.tau)
            loss = loss + s.progress_weight * p.sum() / len(idx)
    n_reg = max(1, round(len(idx) * s.regulariser_share))
    if s.goal_peak > 0 and len(pool.goal_idx):
        loss = loss + s.goal_peak * _goal_peak_loss(model, pool, n_reg, s, device, rng)
    if s.away > 0 and len(pool.away_idx):
        loss = loss + s.away * _away_loss(model, pool, n_reg, s, device, rng)
    if s.cross_demo > 0 and model.input == "state":
        ea, eb = pool.cross_pairs(n_reg, s.cross_demo, rng)
        if len(ea):
            r_cross = _score(model, shift(pool.pair(ea, eb), np.arange(len(ea))), device)[0]
            loss = loss + obj.ranking_loss(r_cross, s.tau).sum() / n_reg
    return loss, float(loss.detach()), hits


def goal_object(demos: list[Demo], frames: int, pre: PreprocessSettings, rgb) -> dict | None:
    """The object at the goal as this model's input shows it: how its pixels are found (``focus``: the
    kept pixels of the object's hue; ``colour``: its colour in carrier-hidden whole frames) and their
    median count over every demo's last ``frames`` frames. None where the input cannot pick it out."""
    if pre.colour != "rgb" or not (pre.focus or rgb):
        return None
    goal = np.concatenate([d.frames[-frames:] for d in demos])
    masks = object_masks(goal, pre.focus) if pre.focus else colour_masks(goal, rgb)
    out = {"rule": "focus" if pre.focus else "colour", "goal_px": float(np.median(masks.sum((1, 2))))}
    if not pre.focus:
        out["rgb"] = [float(c) for c in rgb]
    return out


def _goal_peak_loss(model: TaskFunction, pool: _Pool, n: int, s: TrainSettings, device, rng) -> torch.Tensor:
    """Mean goal-peak ranking loss of n displaced goal frames: R(near -> goal) > 0, R(far -> near) > 0."""
    pick = rng.integers(0, len(pool.goal_idx), n)
    goal = pool.frames[torch.as_tensor(pool.goal_idx[pick])]
    masks = pool.goal_masks[torch.as_tensor(pick)]
    reach = s.goal_reach * goal.shape[-1]
    if s.goal_reach_far is not None:  # drawn only when set, so other runs keep their random stream
        reach = np.where(rng.random(n) < 0.5, s.goal_reach_far * goal.shape[-1], reach)
    near_m, far_m = goal_peak.sample_moves(n, reach, s.goal_scale, rng, s.goal_ratio)
    behind = None
    if s.goal_behind > 0:  # drawn only when set, so other runs keep their random stream
        behind = rng.random(n) < s.goal_behind
        # beyond the target is further from the camera: smaller
        near_m, far_m = ((o, np.where(behind, np.minimum(k, 1 / k), k)) for o, k in (near_m, far_m))
    near, far = goal_peak.displace(goal, masks, *near_m, behind), goal_peak.displace(goal, masks, *far_m, behind)
    shift = _augmenter(n, s, pool, rng)  # both pairs of a sample share one augmentation
    to_goal = _score(model, shift((near, goal)), device)[0]
    inward = _score(model, shift((far, near)), device)[0]
    loss = (obj.ranking_loss(to_goal, s.tau) + obj.ranking_loss(inward, s.tau)).mean()
    if s.goal_gone > 0:
        gone = goal_peak.without_object(goal, masks)
        loss = loss + s.goal_gone * obj.ranking_loss(_score(model, shift((gone, far)), device)[0], s.tau).mean()
    return loss


def _object_masks(pool: _Pool, pre: PreprocessSettings, obj_rgb, notes: list[str]):
    """``masks_of(indices)`` -> (n, H, W) bool object pixels of those pool frames, as the input tells them
    (None, with a note, where it cannot): object-centred focus by the colours' hues; scene-hidden by
    motion (preprocess.moving_masks), with the object's colour where the sidecars name a saturated one
    (what the object covers of the target at its goal); carrier-hidden whole frames by that colour."""
    frames = pool.frames.numpy()
    if pre.focus and pre.colour == "rgb":
        return lambda idx: object_masks(frames[idx], pre.focus)
    if pre.scene_hidden and pre.colour == "rgb":
        moving = moving_masks(frames, pool.demo_of)
        notes.append("goal peak: the object's pixels by motion" + (" and its colour" if obj_rgb else "")
                     + " (scene-hidden frames)")
        return (lambda idx: moving[idx] | colour_masks(frames[idx], obj_rgb)) if obj_rgb else (lambda idx: moving[idx])
    if obj_rgb:
        notes.append("goal peak: the object's pixels by its colour (carrier-hidden whole frames)")
        return lambda idx: colour_masks(frames[idx], obj_rgb)
    notes.append("goal peak: off (needs RGB input that tells the object's pixels: object-centred, scene-hidden, "
                 "or carrier-hidden with a saturated object colour in the sidecars)")
    return None


def _away_loss(model: TaskFunction, pool: _Pool, n: int, s: TrainSettings, device, rng) -> torch.Tensor:
    """Mean away ranking loss of n demo frames with their object moved further from its end: R(moved -> frame) > 0."""
    pick = rng.integers(0, len(pool.away_idx), n)
    frames = pool.frames[torch.as_tensor(pool.away_idx[pick])]
    dist = rng.uniform(2.0, max(2.0, s.away_reach * frames.shape[-1]), n)
    masks = pool.away_masks[torch.as_tensor(pick)]
    moved = goal_peak.displace(frames, masks, np.rint(pool.away_dir[pick] * dist[:, None]))
    shift = _augmenter(n, s, pool, rng)
    pair = shift((moved, frames))
    r, h = _score(model, pair, device)
    loss = obj.ranking_loss(r, s.tau).mean()
    if s.away_gone > 0:
        gone = goal_peak.without_object(frames, masks)
        known = None if h is None else (pair[1], h[1])  # the frame as it is, augmented alike in both pairs
        loss = loss + s.away_gone * obj.ranking_loss(_score(model, shift((gone, frames)), device, known)[0], s.tau).mean()
    return loss


def _load_inputs(paths: list[Path], pre: PreprocessSettings, cache_dir: Path, bar: bool) -> list[Demo]:
    demos = []
    it = tqdm(paths, desc="preprocess", unit="demo", file=sys.stderr, disable=not bar or len(paths) < 2)
    for p in it:
        demos.append(load_demo(p, pre, cache_dir))
    return demos


def _old_demos(records: list[dict], pre: PreprocessSettings, cache_dir: Path, notes: list[str]) -> list[Demo]:
    """Demos named in a model sidecar: from their file when unchanged, else from the cache by hash."""
    out = []
    for r in records:
        p = Path(r["path"])
        if p.exists() and content_hash(p) == r["sha256"]:
            out.append(load_demo(p, pre, cache_dir, sha256=r["sha256"]))
            continue
        d = load_cached(r["sha256"], pre, cache_dir, r.get("name", p.stem), r["path"])
        if d is None:
            notes.append(f"earlier demo {r['path']} (sha256 {r['sha256'][:12]}) is gone and not cached: skipped")
        else:
            out.append(d)
    return out


def _diagnostic(name: str, run, fmt, model, pre, task, sizes, notes: list[str], level=None) -> dict | None:
    """Run a robot-side diagnostic `run(runner)` on the trained model (the robot probe, the field check),
    log `fmt(result)`; None with a note when it fails, since a diagnostic must not lose a trained model."""
    from services.reward.model import TaskFunctionRunner

    meta = {"task": task, "input": pre.model_dump(mode="json"), "source_size": next(iter(sizes)) if sizes else None,
            "goal_level": None if level is None else level.tolist()}
    try:
        return _run_diagnostic(name, run, fmt, TaskFunctionRunner(model, meta, device=next(model.parameters()).device),
                               notes)
    finally:
        model.train()


def _run_diagnostic(name: str, run, fmt, runner, notes: list[str]) -> dict | None:
    """`run(runner)`, logged by `fmt`; None with a note when it fails."""
    try:
        result = run(runner)
    except Exception as e:  # reported in the notes: the trained model is kept
        notes.append(f"{name} failed: {type(e).__name__}: {e}")
        return None
    _log(fmt(result))
    return result


def _robot_probe(model, pre, task, sizes, s: TrainSettings, notes: list[str]) -> dict | None:
    if not s.probe or s.probe_starts < 1:
        return None
    try:
        from services.scene import TASKS
    except ImportError:
        return None
    if task not in TASKS:
        return None
    from tools.train.probe import format_probe, robot_probe

    return _diagnostic("robot probe", lambda r: robot_probe(r, task, starts=s.probe_starts, seed=s.seed),
                       format_probe, model, pre, task, sizes, notes)


def _field_run(task, camera, s: TrainSettings, notes: list[str]):
    """(run, fmt) of the field check for `_diagnostic`, or None when it is off or the scene is not simulated."""
    if not s.field or not camera:
        return None
    try:
        from services.scene import CAMERAS, TASKS
    except ImportError:
        return None
    if task not in TASKS or camera not in CAMERAS:
        notes.append(f"field check: skipped (task {task!r} or camera {camera!r} is not a simulated one)")
        return None
    from tools.train.field import field_cache_dir, field_check, format_field

    return (lambda r: field_check({camera: r}, task, seed=s.seed, cache_dir=field_cache_dir())), format_field


def _field_check(model, pre, task, camera, sizes, s: TrainSettings, notes: list[str], level=None) -> dict | None:
    check = _field_run(task, camera, s, notes)
    return None if check is None else _diagnostic("field check", *check, model, pre, task, sizes, notes, level)


def _runner_field_check(runner, s: TrainSettings, notes: list[str]) -> dict | None:
    """The field check of a finished runner (an ensemble, or a member taken as the model)."""
    check = _field_run(runner.metadata.get("task"), runner.metadata.get("camera"), s, notes)
    return None if check is None else _run_diagnostic("field check", *check, runner, notes)


DEFAULT_EPOCHS = 8
FAR_REACH = 0.8
"""The default ensemble's second member reaches this share of the input side, the first `goal_reach`."""


def goal_peak_applies(paths: list[Path], hidden: bool, s: TrainSettings) -> bool:
    """Whether training on these demo files (carrier hidden or not) with `s` draws goal-peak copies (as
    train decides it: the ranking objective, RGB input, and the object found by focus colours, by
    motion in scene-hidden frames, or, carrier hidden, by its colour: _object_masks)."""
    if not paths or s.goal_peak <= 0 or s.objective != "ranking" or s.colour != "rgb":
        return False
    return bool(resolve_focus(paths, s.focus, [], hidden)) or (
        hidden and (resolve_scene_hidden(paths) or object_colour(paths) is not None))


def resolve_defaults(demo_paths, s: TrainSettings) -> TrainSettings:
    """The default ensemble (two reaches where the goal peak applies, else one task function) and the
    default epochs (shared among an ensemble's members) made explicit."""
    update: dict = {}
    ensemble = s.ensemble
    if ensemble is None:
        ensemble = ()
        if not s.resume:
            paths = (find_demos(demo_paths) if demo_paths else []) + (find_demos(s.eval_demos) if s.eval_demos else [])
            hidden = bool(paths) and resolve_carrier_hidden(paths)
            if goal_peak_applies(paths, hidden, s):
                near = resolve_goal_reach(s.goal_reach, hidden and not resolve_scene_hidden(paths), [])
                ensemble = (near, FAR_REACH) if near != FAR_REACH else ()
        update["ensemble"] = ensemble
    if s.epochs is None:
        update["epochs"] = -(-DEFAULT_EPOCHS // len(ensemble)) if len(ensemble) > 1 else DEFAULT_EPOCHS
    return s.model_copy(update=update) if update else s


def _made_once(store: dict | None, key: tuple, make):
    """make(), or what an earlier member of the same ensemble made under `key` (store: that ensemble's,
    kept for the run; None: nothing shared)."""
    if store is None:
        return make()
    if key not in store:
        store[key] = make()
    return store[key]


def _training_pool(train_demos: list[Demo], pre: PreprocessSettings, s: TrainSettings, need_back: bool, occlude: bool,
                   obj_rgb) -> tuple[_Pool, list[str]]:
    """The frames and anchors of the training demos, with the goal-peak and away frames and their object
    masks where they apply; and the notes that say how the object's pixels were found."""
    notes: list[str] = []
    pool = _Pool(train_demos, pre.gap, s.progress_gaps, need_back=need_back, focus=occlude)
    if s.goal_peak > 0 and s.objective == "ranking":
        masks_of = _object_masks(pool, pre, obj_rgb, notes)
        if masks_of is not None:
            pool.set_goal_frames(train_demos, s.goal_frames, masks_of)
            if s.away > 0 and pre.object_centred:
                pool.set_away_frames(masks_of(np.arange(len(pool.frames))))
    return pool, notes


def train(demo_paths, out_path: str | Path, settings: TrainSettings | None = None, *,
          _shared: dict | None = None) -> TrainResult:
    """Train (or, with settings.resume, continue training) a task function; write model, sidecar, curve.

    _shared: _train_ensemble's store, so that its members, which differ only in their goal reach,
    decode the demos and find the object's pixels once (the same frames and masks for each)."""
    s = resolve_defaults(demo_paths, settings or TrainSettings())
    if s.resume:
        if "ensemble" in s.model_fields_set and len(s.ensemble) > 1:
            raise TrainError("--resume continues one task function, not an ensemble: give a single --ensemble value")
        s = s.model_copy(update={"ensemble": ()})
    elif len(s.ensemble) > 1:
        return _train_ensemble(demo_paths, Path(out_path), s)
    elif len(s.ensemble) == 1:
        s = s.model_copy(update={"goal_reach": s.ensemble[0], "ensemble": ()})
    t_start = time.perf_counter()
    notes: list[str] = []
    out_path = Path(out_path)
    cache_dir = Path(s.cache_dir) if s.cache_dir else default_cache_dir()
    if s.threads:
        torch.set_num_threads(s.threads)
    torch.manual_seed(s.seed)
    rng = np.random.default_rng(s.seed)
    device = resolve_device(s.device)

    paths = find_demos(demo_paths) if demo_paths else []
    eval_paths = find_demos(s.eval_demos) if s.eval_demos else []
    history: list[dict] = []
    epochs_before = 0
    if s.resume:
        if "ensemble" in read_metadata(s.resume):
            raise TrainError(f"--resume {s.resume} is an ensemble file: --resume continues one task function "
                             "(train it with --ensemble off), or train anew on all the demos")
        model, meta = load_model(s.resume, device="cpu")
        pre = PreprocessSettings.model_validate(meta["input"])
        wanted = {"size": s.size, "colour": s.colour, "gap": s.gap}
        for k, v in wanted.items():
            if k in s.model_fields_set and getattr(pre, k) != v:
                raise TrainError(f"--resume model has {k}={getattr(pre, k)!r}, not {v!r}: drop the option")
        if "d" in s.model_fields_set and s.d != model.d:
            raise TrainError(f"--resume model has d={model.d}, not {s.d}")
        if s.input is not None and s.input != model.input:
            raise TrainError(f"--resume model has input={model.input!r}, not {s.input!r}: drop the option")
        if s.antisymmetric is not None and s.antisymmetric != model.antisymmetric:
            raise TrainError(f"--resume model has antisymmetric={model.antisymmetric}: drop the option")
        # Objective settings not given explicitly continue as the model was trained.
        prev = meta.get("objective", {})
        carry = {"objective": prev.get("name"), "tau": prev.get("tau"), "sigma0_sq": prev.get("sigma0_sq"),
                 "progress": prev.get("progress"), "progress_gaps": prev.get("progress_gaps"),
                 "progress_weight": prev.get("progress_weight"), "cross_demo": prev.get("cross_demo"),
                 "goal_peak": prev.get("goal_peak"), "goal_frames": prev.get("goal_frames"),
                 "goal_reach": prev.get("goal_reach"), "goal_reach_far": prev.get("goal_reach_far"),
                 "goal_scale": prev.get("goal_scale"), "goal_ratio": prev.get("goal_ratio"), "goal_gone": prev.get("goal_gone"),
                 "goal_behind": prev.get("goal_behind"), "away": prev.get("away"), "away_reach": prev.get("away_reach"),
                 "away_gone": prev.get("away_gone")}
        update = {k: v for k, v in carry.items() if v is not None and k not in s.model_fields_set}
        if "sigma0_sq" in update and "confidence" in s.model_fields_set:
            update.pop("sigma0_sq")
        s = s.model_copy(update=update)
        data = meta.get("data", {})
        old_train = _old_demos(data.get("train", []), pre, cache_dir, notes)
        old_hold = _old_demos(data.get("holdout", []), pre, cache_dir, notes)
        known = {d.sha256 for d in old_train + old_hold}
        new = [d for d in _load_inputs(paths, pre, cache_dir, s.progress_bar) if d.sha256 not in known]
        train_demos = old_train + new
        hold_demos = _load_inputs(eval_paths, pre, cache_dir, s.progress_bar) if eval_paths else old_hold
        history = list(meta.get("history", []))
        epochs_before = int(meta.get("training", {}).get("epochs_total", 0))
        notes.append(f"resumed from {s.resume}: {len(old_train)} earlier + {len(new)} new training demos")
        task = meta.get("task") or s.task or "stack_blocks"
    else:
        crop = resolve_crop(paths + eval_paths, s.crop, s.crop_box)
        hidden = resolve_carrier_hidden(paths + eval_paths)
        focus = resolve_focus(paths + eval_paths, s.focus, notes, hidden)
        pre = PreprocessSettings(size=s.size, colour=s.colour, crop=crop, gap=s.gap, focus=focus, carrier_hidden=hidden,
                                 scene_hidden=resolve_scene_hidden(paths + eval_paths))
        loaded = pre.model_dump_json(), str(cache_dir)
        demos = _made_once(_shared, ("demos", *map(str, paths), *loaded),
                           lambda: _load_inputs(paths, pre, cache_dir, s.progress_bar))
        if eval_paths:
            train_demos, hold_demos = demos, _made_once(_shared, ("holdout", *map(str, eval_paths), *loaded),
                                                        lambda: _load_inputs(eval_paths, pre, cache_dir, s.progress_bar))
        elif s.holdout and len(demos) > s.holdout:
            pick = set(rng.choice(len(demos), size=s.holdout, replace=False).tolist())
            train_demos = [d for i, d in enumerate(demos) if i not in pick]
            hold_demos = [d for i, d in enumerate(demos) if i in pick]
        else:
            if s.holdout:
                notes.append(f"only {len(demos)} demos: none held out, diagnostics are on training demos")
            train_demos, hold_demos = demos, []
        model = TaskFunction(s.d, pre.channels, pre.size, antisymmetric=s.use_antisymmetric, dropout=s.dropout,
                             noise_floor=s.noise_floor, input=s.input_kind, head=s.head)
        task = resolve_task(paths + eval_paths, s.task, notes)
    if not train_demos:
        raise TrainError("no training demos: pass demo videos or folders")
    sizes = {d.source_size for d in train_demos + hold_demos if d.source_size}
    if len(sizes) > 1:
        raise TrainError(f"demos have different frame sizes {sorted(sizes)}: a crop box in pixels needs one size")

    if s.erase is None and s.resume:  # continue with the occluders the model was trained with
        s = s.model_copy(update={"erase": meta.get("training", {}).get("erase")})
    occlude = bool(pre.focus) or pre.carrier_hidden  # what covers the object reads as the focus fill
    if s.erase_size is None and s.resume:
        s = s.model_copy(update={"erase_size": meta.get("training", {}).get("erase_size")})
    # scene-hidden frames are object-centred input, not whole frames: the focus defaults hold there
    whole_hidden = pre.carrier_hidden and not pre.scene_hidden
    s = s.model_copy(update={"erase": resolve_erase(paths + eval_paths, s.erase, pre.object_centred, notes,
                                                    hidden=whole_hidden),
                             "erase_size": resolve_erase_size(s.erase_size, whole_hidden, notes),
                             "goal_reach": resolve_goal_reach(s.goal_reach, whole_hidden, notes)})
    model.to(device).train()
    obj_rgb = object_colour(paths + eval_paths) if pre.carrier_hidden and pre.colour == "rgb" else None
    need_back = not model.exactly_antisymmetric
    # everything the pool depends on: a member that would build another pool builds its own
    pool_key = ("pool", *(d.sha256 for d in train_demos), pre.model_dump_json(), tuple(s.progress_gaps), need_back, occlude,
                None if obj_rgb is None else tuple(obj_rgb), s.goal_peak > 0, s.objective, s.goal_frames, s.away > 0)
    pool, pool_notes = _made_once(_shared, pool_key,
                                  lambda: _training_pool(train_demos, pre, s, need_back, occlude, obj_rgb))
    notes += pool_notes
    if s.away > 0 and not len(pool.away_idx):
        notes.append("away negatives: off (object-centred input only: in whole frames the object's old place "
                     "shows as a gray patch, which the ranking could learn instead of the distance)")
    if len(pool) < 1:
        raise TrainError(f"training demos give no samples at gap {pre.gap}: need videos longer than {pre.gap} frames")
    opt = torch.optim.Adam(model.parameters(), lr=s.lr, weight_decay=s.effective_weight_decay)
    n_batches = (len(pool) + s.batch_size - 1) // s.batch_size
    bound = obj.paper_bound(s.sigma0_sq) if s.objective == "paper" else None
    eval_set = hold_demos or train_demos
    bound_text = f" (bound {bound:.2f})" if bound else ""
    _log(
        f"train: {len(train_demos)} demos, {len(pool)} samples ({pool.frames.shape[0]} frames "
        f"{tuple(pool.frames.shape[1:])}), held out {len(hold_demos)}; objective {s.objective}"
        f"{bound_text}, input {model.input}, antisymmetric {model.antisymmetric}, "
        f"progress {s.use_progress}, device {device}"
    )

    t_opt = time.perf_counter()
    seen = 0
    t_eval = 0.0  # per-epoch held-out checks, excluded from samples/s
    stopped = False
    epochs_done = 0
    bar = tqdm(total=s.epochs * n_batches, desc="train", unit="batch", file=sys.stderr, disable=not s.progress_bar)
    for _epoch in range(s.epochs):
        order = rng.permutation(len(pool))
        costs, weights, hits = 0.0, 0, 0
        for b in range(n_batches):
            if s.time_budget and time.perf_counter() - t_opt > s.time_budget:
                stopped = True
                break
            idx = order[b * s.batch_size : (b + 1) * s.batch_size]
            loss, cost, h = _batch_loss(model, pool, idx, s, device, rng)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            costs += cost * len(idx)
            weights += len(idx)
            hits += h
            seen += len(idx)
            bar.update(1)
        if weights == 0:  # the budget ran out exactly at an epoch boundary
            notes.append(f"time budget {s.time_budget:.0f} s reached after epoch {epochs_done} of {s.epochs}")
            break
        epochs_done += 1
        row = {"epoch": epochs_before + epochs_done, "cost": costs / max(weights, 1), "train_rank": hits / max(weights, 1)}
        if hold_demos and s.eval_every and (epochs_done % s.eval_every == 0):
            t_e = time.perf_counter()
            row["holdout_rank"] = evaluate(model, hold_demos, pre.gap, full=False)["rank_share"]
            t_eval += time.perf_counter() - t_e
        history.append(row)
        bar.set_postfix(cost=f"{row['cost']:.3f}", rank=f"{row.get('holdout_rank', row['train_rank']):.2f}")
        if stopped:
            notes.append(f"time budget {s.time_budget:.0f} s reached in epoch {epochs_done} of {s.epochs} (partial)")
            break
    bar.close()
    t_train = time.perf_counter() - t_opt
    sps = seen / (t_train - t_eval) if t_train > t_eval else 0.0

    metrics = evaluate(model, eval_set, pre.gap)
    metrics["on"] = "held-out demos" if hold_demos else "training demos"
    if hold_demos and "holdout_rank" not in history[-1]:
        history[-1]["holdout_rank"] = metrics["rank_share"]
    probe = _robot_probe(model, pre, task, sizes, s, notes)
    if probe is not None:
        metrics["robot_probe"] = probe
    camera = next((d.sidecar.get("_camera") for d in train_demos if d.sidecar.get("_camera")), None)
    if camera is None and s.resume:
        camera = meta.get("camera")
    level = goal_peak.goal_level(model, train_demos + hold_demos, s.goal_frames) if model.input == "state" else None
    field = _field_check(model, pre, task, camera, sizes, s, notes, level)
    if field is not None:
        metrics["field"] = field
    total_s = time.perf_counter() - t_start
    final_cost = history[-1]["cost"]
    meta = {
        "task": task,
        "camera": camera,
        "d": model.d,
        "input": pre.model_dump(mode="json"),
        "source_size": next(iter(sizes)) if sizes else None,
        "objective": {
            "name": s.objective,
            "sigma0_sq": s.sigma0_sq,
            "confidence": obj.confidence_from_sigma0_sq(s.sigma0_sq),
            "bound": obj.paper_bound(s.sigma0_sq),
            "tau": s.tau,
            "antisymmetric": model.antisymmetric,
            "input": model.input,
            "progress": s.use_progress,
            "progress_gaps": list(s.progress_gaps),
            "progress_weight": s.progress_weight,
            "cross_demo": s.cross_demo if model.input == "state" else 0.0,
            "goal_peak": s.goal_peak if len(pool.goal_idx) else 0.0,
            "goal_frames": s.goal_frames,
            "goal_reach": s.goal_reach,
            "goal_reach_far": s.goal_reach_far,
            "goal_scale": s.goal_scale,
            "goal_ratio": s.goal_ratio,
            "goal_gone": s.goal_gone,
            "goal_behind": s.goal_behind,
            "away": s.away if len(pool.away_idx) else 0.0,
            "away_reach": s.away_reach,
            "away_gone": s.away_gone if len(pool.away_idx) else 0.0,
        },
        "training": {
            "goal_peak_used": bool(len(pool.goal_idx)),
            "epochs": epochs_done,
            "epochs_total": epochs_before + epochs_done,
            "batch_size": s.batch_size,
            "regulariser_share": s.regulariser_share,
            "lr": s.lr,
            "weight_decay": s.effective_weight_decay,
            "dropout": model.dropout,
            "shift": s.shift,
            "erase": s.erase,
            "erase_independent": s.erase_independent,
            "erase_size": s.erase_size,
            "seed": s.seed,
            "samples": len(pool),
            "samples_per_s": sps,
            "train_time_s": t_train,
            "total_time_s": total_s,
            "stopped_by_time_budget": stopped,
            "device": str(device),
            "threads": torch.get_num_threads(),
            "resumed_from": str(s.resume) if s.resume else None,
        },
        # R(x -> goal) = tanh(goal_level - potential(x)): the servo's evidence of being done (state input)
        "goal_level": None if level is None else [float(v) for v in level],
        # how much of the object the input shows at the goal: the reward service's out-of-view check
        "goal_object": goal_object(train_demos, s.goal_frames, pre, obj_rgb),
        "data": {"train": [d.record() for d in train_demos], "holdout": [d.record() for d in hold_demos]},
        "final_cost": final_cost,
        "history": history,
        "metrics": metrics,
        "notes": notes,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    save_model(out_path, model, meta)
    curve = out_path.with_name(out_path.name.removesuffix(".safetensors") + ".curve.png")
    plot_learning_curve(
        history, curve, s.objective, bound=bound,
        title=f"{task}: {s.objective}, {len(train_demos)} demos, {pre.size} px {pre.colour}",
    )
    for n in notes:
        _log(f"note: {n}")
    _log(f"done: {epochs_done} epochs in {t_train:.1f} s ({sps:.0f} samples/s), final cost {final_cost:.4f}")
    _log(f"diagnostics on {metrics['on']}: {format_metrics(metrics)}")
    return TrainResult(
        model_path=out_path,
        sidecar_path=Path(str(out_path) + ".json"),
        curve_path=curve,
        metrics=metrics,
        history=history,
        epochs=epochs_done,
        time_s=total_s,
        train_s=t_train,
        samples_per_s=sps,
        samples=len(pool),
        final_cost=final_cost,
        notes=notes,
    )


def _train_ensemble(demo_paths, out_path: Path, s: TrainSettings) -> TrainResult:
    """One training run per goal reach of `s.ensemble`, written as one ensemble file; the field check
    (the servo's view) runs on the ensemble, the other diagnostics per member. Where the goal peak does
    not apply the reach changes nothing: the first member is then the model."""
    from services.reward.model import EnsembleRunner, TaskFunctionRunner, save_ensemble

    stem = out_path.name.removesuffix(".safetensors")
    results: list[TrainResult] = []
    shared: dict = {}  # the decoded demos and the training pool, made by the first member
    for i, reach in enumerate(s.ensemble):
        _log(f"ensemble member {i + 1}/{len(s.ensemble)}: goal reach {reach}")
        part = out_path.with_name(f"{stem}.member{i}.safetensors")
        results.append(train(demo_paths, part, s.model_copy(update={"ensemble": (), "goal_reach": reach, "field": False}),
                             _shared=shared))
        if i == 0 and not json.loads(results[0].sidecar_path.read_text())["training"]["goal_peak_used"]:
            _log("ensemble: the goal peak does not apply to these demos, so one task function (the reach changes nothing)")
            return _single(results[0], out_path, s)
    members = [TaskFunctionRunner.from_file(r.model_path, device="cpu") for r in results]
    first = members[0].metadata
    meta = {k: v for k, v in first.items() if k not in ("architecture", "goal_level", "history", "metrics",
                                                           "final_cost", "format", "format_version", "torch_version")}
    meta["ensemble_reaches"] = list(s.ensemble)
    notes = [n for r in results for n in r.notes]
    field = _runner_field_check(EnsembleRunner(members, meta), s, notes)
    meta["metrics"] = {} if field is None else {"field": field}  # where a single model's sidecar keeps it
    meta["notes"] = notes
    save_ensemble(out_path, [(m.model, m.metadata) for m in members], meta)
    for r in results:  # the members live on inside the ensemble file; their curves stay beside it
        r.model_path.unlink(missing_ok=True)
        r.sidecar_path.unlink(missing_ok=True)
    return TrainResult(
        model_path=out_path, sidecar_path=Path(str(out_path) + ".json"), curve_path=results[0].curve_path,
        metrics=results[0].metrics, history=results[0].history, epochs=sum(r.epochs for r in results),
        time_s=sum(r.time_s for r in results), train_s=sum(r.train_s for r in results),
        samples_per_s=float(np.mean([r.samples_per_s for r in results])), samples=results[0].samples,
        final_cost=float(np.mean([r.final_cost for r in results])), notes=notes,
    )


def _single(result: TrainResult, out_path: Path, s: TrainSettings) -> TrainResult:
    """The ensemble's first member as the model at `out_path`, with the field check it was trained without."""
    from services.reward.model import TaskFunctionRunner

    runner = TaskFunctionRunner.from_file(result.model_path, device="cpu")
    meta = runner.metadata
    field = _runner_field_check(runner, s, meta["notes"])
    if field is not None:
        meta["metrics"]["field"] = result.metrics["field"] = field
    save_model(out_path, runner.model, meta)
    curve = out_path.with_name(out_path.name.removesuffix(".safetensors") + ".curve.png")
    os.replace(result.curve_path, curve)
    result.model_path.unlink()
    result.sidecar_path.unlink()
    result.model_path, result.sidecar_path, result.curve_path = out_path, Path(str(out_path) + ".json"), curve
    result.notes = meta["notes"]
    return result


def summary_json(result: TrainResult) -> str:
    return json.dumps(
        {
            "model": str(result.model_path),
            "curve": str(result.curve_path),
            "epochs": result.epochs,
            "time_s": round(result.time_s, 2),
            "samples_per_s": round(result.samples_per_s, 1),
            "final_cost": result.final_cost,
            "metrics": {k: v for k, v in result.metrics.items() if k != "per_demo"},
        },
        indent=2,
    )


__all__ = ["TrainSettings", "TrainResult", "TrainError", "train", "DemoError"]
