"""The task function T(ds) -> R in [-1, 1]^d, its model file, and a runner for raw frames.

(A little over 400 lines: network, file format and runner change together whenever the model
does, and the reward service needs all three and nothing else.)

Network (the paper's Fig. 3 shape: three convolutions, two fully connected layers, tanh output
of the task DOF d). Input is a uint8 state change ``ds = (b - a) mod 256`` scaled to [0, 1].

Antisymmetric variant (default): with g the network up to the last linear layer's
pre-activation, ``T(ds) = tanh(g(ds) - g((-ds) mod 256))``. Since ``(-ds+) mod 256 = ds-``,
this gives ``T(ds-) = -T(ds+)`` and ``T(0) = 0`` exactly (without it T(0) came out near -1: a
bias ``R = J dq`` cannot fit), and tanh of the difference keeps the output in [-1, 1] with
useful gradients (0.5 * (tanh g - tanh g') would halve them and saturate both halves).

State-pair variant (``input="state"``): the network g sees one prepared frame and
``T(a, b) = tanh(g(b) - g(a))``. The paper's ds hides whatever did not move, and the target of a
stacking or insertion task never moves, so a ds network has to learn where the goal is as a
field over absolute image positions; g sees object and target together. The reward of a chain
of moves then sums to g(end) - g(start) up to tanh, so no loop of moves is rewarded all round
(the servo cannot circle a spot the model keeps rewarding), and T(a, a) = 0, T(b, a) = -T(a, b)
hold exactly, as for the antisymmetric ds network. Every caller goes through ``pair(a, b)``,
which is the same call for both inputs.

Model file: safetensors weights whose header carries the architecture and the whole metadata
(so the file alone is enough), plus a readable JSON sidecar ``<path>.json`` with the same
metadata. Loading never unpickles anything.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from services.reward.preprocess import (
    Preprocess,
    PreprocessError,
    PreprocessSettings,
    colour_masks,
    object_masks,
)

FORMAT = "eyehand-task-function"
FORMAT_VERSION = 1


class ModelFileError(ValueError):
    """A model file or its sidecar is missing, unreadable or does not describe a task function."""


INPUTS = ("change", "state")
HEADS = ("flat", "keypoints")


class SpatialSoftArgmax(nn.Module):
    """Feature maps (N, C, H, W) -> (N, 3C): each channel's soft-argmax position (x, y in [-1, 1])
    and its mean activation (how much of it there is: an object's size, 0 when it left the input).

    Why: a flattened map feeds every image cell to its own weights, so where the demos never put the
    object those weights are untrained and the far field is arbitrary; positions are a few numbers
    whose function a small MLP learns from the demos and the goal-peak copies and extends smoothly
    (Levine et al., "End-to-end training of deep visuomotor policies", 2016, use the same layer)."""

    def __init__(self, channels: int):
        super().__init__()
        # Each map is scaled by its own contrast (peak over mean) before the softmax, so its sharpness
        # does not depend on the activations' scale: a fresh network's maps differ by about 1% and a
        # fixed temperature would read them as uniform (every position the centre, nothing to learn).
        self.log_sharpness = nn.Parameter(torch.full((channels,), math.log(10.0)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, c, h, w = x.shape
        flat = x.reshape(n, c, h * w)
        peak, mean = flat.amax(-1, keepdim=True), flat.mean(-1, keepdim=True)
        z = (flat - peak) / (peak - mean + 1e-4) * self.log_sharpness.exp()[None, :, None]
        p = torch.softmax(z, dim=-1).reshape(n, c, h, w)
        ys = torch.linspace(-1.0, 1.0, h, device=x.device, dtype=x.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=x.device, dtype=x.dtype)
        ex = (p.sum(2) * xs).sum(-1)
        ey = (p.sum(3) * ys).sum(-1)
        return torch.cat([ex, ey, flat.mean(-1)], dim=1)


class TaskFunction(nn.Module):
    """R(a -> b) in [-1, 1]^d from uint8 prepared frames: T(ds) of the state change, or g(b) - g(a)."""

    def __init__(
        self,
        d: int,
        in_channels: int,
        size: int,
        antisymmetric: bool = True,
        channels: Sequence[int] = (16, 32, 32),
        hidden: int = 64,
        dropout: float = 0.0,
        noise_floor: int = 0,
        input: str = "change",
        head: str = "flat",
    ):
        super().__init__()
        if input not in INPUTS:
            raise ValueError(f"input {input!r} is invalid: use one of {INPUTS}")
        if head not in HEADS:
            raise ValueError(f"head {head!r} is invalid: use one of {HEADS}")
        self.input = input
        self.head = head
        if not 1 <= d <= 64:
            raise ValueError(f"d {d} is out of range: use 1..64 task DOF")
        if in_channels not in (1, 3):
            raise ValueError(f"in_channels {in_channels} is invalid: use 1 (gray) or 3 (rgb)")
        if not 16 <= size <= 512:
            raise ValueError(f"size {size} is out of range: use 16..512 pixels")
        self.d = d
        self.in_channels = in_channels
        self.size = size
        self.antisymmetric = antisymmetric
        self.channels = tuple(int(c) for c in channels)
        self.hidden = int(hidden)
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout {dropout} is out of range: use 0 <= dropout < 1")
        self.dropout = float(dropout)
        if not 0 <= noise_floor <= 32:
            raise ValueError(f"noise_floor {noise_floor} is out of range: use 0..32 grey levels")
        self.noise_floor = int(noise_floor)
        c1, c2, c3 = self.channels
        # A large stride-4 first layer (as in DQN) makes 128-160 px affordable on 2 CPU
        # cores (~1,400 train samples/s at 128 px vs ~500 with stride 2). The keypoint head keeps
        # the last map at the second's resolution (stride 1): a position needs cells to choose from.
        self.features = nn.Sequential(
            nn.Conv2d(in_channels, c1, 8, 4, 2),
            nn.ReLU(),
            nn.Conv2d(c1, c2, 4, 2, 1),
            nn.ReLU(),
            nn.Conv2d(c2, c3, 3, 2 if head == "flat" else 1, 1),
            nn.ReLU(),
        )
        self.keypoints = SpatialSoftArgmax(c3) if head == "keypoints" else None
        with torch.no_grad():
            n = self.embed(torch.zeros(1, in_channels, size, size)).shape[1]
        self.fc1 = nn.Linear(n, self.hidden)
        self.drop = nn.Dropout(self.dropout)
        self.fc2 = nn.Linear(self.hidden, d)

    def config(self) -> dict[str, Any]:
        return {
            "d": self.d,
            "in_channels": self.in_channels,
            "size": self.size,
            "antisymmetric": self.antisymmetric,
            "channels": list(self.channels),
            "hidden": self.hidden,
            "dropout": self.dropout,
            "noise_floor": self.noise_floor,
            "input": self.input,
            "head": self.head,
        }

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        """Float input in [0, 1] -> (N, n) what fc1 reads: the flattened map, or its keypoints."""
        f = self.features(x)
        return f.flatten(1) if self.keypoints is None else self.keypoints(f)

    def pre_activation(self, x: torch.Tensor) -> torch.Tensor:
        """g(x): float input in [0, 1] -> (N, d) before tanh."""
        return self.fc2(self.drop(torch.relu(self.fc1(self.embed(x)))))

    @property
    def exactly_antisymmetric(self) -> bool:
        """T(b, a) = -T(a, b) by construction (the antisymmetric ds network or the state input)."""
        return self.antisymmetric or self.input == "state"

    def pair(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """R(a -> b) for prepared uint8 frames a, b of shape (N, C, size, size)."""
        if self.input == "change":
            return self(b - a)  # uint8 subtraction wraps mod 256: the paper's ds
        n = a.shape[0]
        h = self.hidden_of(torch.cat([a, b]))
        return self.from_hidden(h[:n], h[n:])

    def hidden_of(self, x: torch.Tensor) -> torch.Tensor:
        """State input: h(x), the last hidden layer, of prepared uint8 frames (N, C, size, size)."""
        self._check(x, "frame")
        return torch.relu(self.fc1(self.embed(_unit(x))))

    def from_hidden(self, ha: torch.Tensor, hb: torch.Tensor) -> torch.Tensor:
        """R(a -> b) from h(a) and h(b) (``hidden_of``): training scores a frame that two pairs share once."""
        # g(b) - g(a) = W2 (h(b) - h(a)): dropout on the difference gives both frames one mask (two
        # masks would add noise larger than the few-pixel change being scored); the bias cancels.
        return torch.tanh(nn.functional.linear(self.drop(hb - ha), self.fc2.weight))

    def potential(self, x: torch.Tensor) -> torch.Tensor:
        """State input: W2 h(x) for prepared uint8 frames (N, C, size, size), the g that ``pair``
        differences (without the bias, which cancels there). Its level at the demos' goal frames,
        stored as ``goal_level``, makes R(x -> goal) = tanh(goal_level - potential(x))."""
        if self.input != "state":
            raise TypeError("only a state-input task function scores a frame on its own")
        self._check(x, "frame")
        h = torch.relu(self.fc1(self.embed(_unit(x))))
        return nn.functional.linear(self.drop(h), self.fc2.weight)

    def pair_and_goal(self, a: torch.Tensor, b: torch.Tensor,
                      goal_level: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(R(a -> b), R(b -> goal)) in one pass over both frames (state input)."""
        self._check(a, "frame")
        self._check(b, "frame")
        n = a.shape[0]
        h = torch.relu(self.fc1(self.embed(_unit(torch.cat([a, b])))))
        w = self.fc2.weight
        r = torch.tanh(nn.functional.linear(self.drop(h[n:] - h[:n]), w))
        return r, torch.tanh(goal_level - nn.functional.linear(self.drop(h[n:]), w))

    def _check(self, x: torch.Tensor, what: str) -> None:
        if x.dtype != torch.uint8:
            raise TypeError(f"TaskFunction takes uint8 {what}s, got {x.dtype}")
        if x.ndim != 4 or tuple(x.shape[1:]) != (self.in_channels, self.size, self.size):
            raise ValueError(
                f"{what} shape {tuple(x.shape)} is invalid: need (N, {self.in_channels}, {self.size}, {self.size})"
            )

    def forward(self, ds: torch.Tensor) -> torch.Tensor:
        if self.input != "change":
            raise TypeError("a state-input task function scores frame pairs: call pair(a, b)")
        self._check(ds, "state change")
        ds = drop_small_changes(ds, self.noise_floor)
        x = _unit(ds)
        if not self.antisymmetric:
            return torch.tanh(self.pre_activation(x))
        neg = _unit(negate_change(ds))
        # One batched pass over [ds, -ds] is cheaper than two calls.
        g = self.pre_activation(torch.cat([x, neg]))
        n = ds.shape[0]
        return torch.tanh(g[:n] - g[n:])


def _unit(x: torch.Tensor) -> torch.Tensor:
    """uint8 frames (N, C, H, W) -> float in [0, 1], stored channels-last, which CPU convolutions
    run faster on (`eyehand bench train --no-train`), with the same values."""
    if x.device.type != "cpu" or x.shape[1] == 1:  # one channel: channels-last is the plain layout
        return x.contiguous(memory_format=torch.channels_last).float().div_(255.0)
    # on the CPU, OpenCV interleaves uint8 planes much faster than torch's strided copy does
    planes = x.numpy()
    hwc = np.empty((planes.shape[0], *planes.shape[2:], planes.shape[1]), np.uint8)
    for frame, out in zip(planes, hwc, strict=True):
        cv2.merge(list(np.ascontiguousarray(frame)), dst=out)
    return torch.from_numpy(hwc).float().div_(255.0).permute(0, 3, 1, 2)


def drop_small_changes(ds: torch.Tensor, floor: int) -> torch.Tensor:
    """Zero the changes of at most `floor` grey levels (either sign).

    Video codecs leave low-amplitude noise in every frame difference (mp4v: |ds| <= 4 for 99% of
    the pixels a lossless render leaves at 0). A model trained on compressed demonstrations and
    run on raw camera frames then sees another input distribution; dropping small changes on both
    sides removes that gap. Symmetric, so it commutes with negation: T(0) = 0 and antisymmetry hold.
    """
    if floor <= 0:
        return ds
    signed = ds.to(torch.int16)
    signed = torch.where(signed > 127, signed - 256, signed)
    return ds.masked_fill(signed.abs() <= floor, 0)


def negate_change(ds: torch.Tensor) -> torch.Tensor:
    """(-ds) mod 256 for a uint8 tensor: ds+ -> ds-."""
    return torch.remainder(-ds.to(torch.int16), 256).to(torch.uint8)


# ---------------------------------------------------------------------------- model files


def sidecar_path(path: str | os.PathLike) -> Path:
    return Path(str(path) + ".json")


def save_model(path: str | os.PathLike, model: TaskFunction, metadata: dict[str, Any]) -> Path:
    """Write safetensors weights to ``path`` and the metadata to ``<path>.json``.

    ``metadata`` should hold at least ``input`` (PreprocessSettings fields) and ``task``;
    the architecture is added here. Written to temporary names first, then renamed, so a
    crash never leaves a half-written model in place.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(metadata)
    meta["format"] = FORMAT
    meta["format_version"] = FORMAT_VERSION
    meta["architecture"] = model.config()
    meta.setdefault("d", model.d)
    meta["torch_version"] = torch.__version__
    return _write(path, {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, meta)


def _write(path: Path, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> Path:
    """Weights with the metadata in their header, and the sidecar: temporary names first, then renamed."""
    text = json.dumps(meta, indent=2, sort_keys=True, default=_json_default)
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata={"eyehand": text})
    side = sidecar_path(path)
    side_tmp = side.with_name(side.name + ".tmp")
    side_tmp.write_text(text + "\n")
    os.replace(tmp, path)
    os.replace(side_tmp, side)
    return path


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def read_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """The model's metadata: the sidecar if present (people may annotate it), else the header copy."""
    path = Path(path)
    side = sidecar_path(path)
    if side.exists():
        try:
            return json.loads(side.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ModelFileError(f"model sidecar {side} is unreadable: {e}") from e
    return _header_metadata(path)


def _header_metadata(path: Path) -> dict[str, Any]:
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get("eyehand")
    except (OSError, SafetensorError) as e:
        raise ModelFileError(f"model file {path} is unreadable: {e}") from e
    if raw is None:
        raise ModelFileError(f"model file {path} has no eyehand metadata: not a task function file")
    return json.loads(raw)


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    if isinstance(device, torch.device):
        return device
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ModelFileError(f"device {device!r} requested but CUDA is not available: use 'cpu' or 'auto'")
    return torch.device(device)


def load_model(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[TaskFunction, dict]:
    """Load weights (safetensors, no pickle) and metadata; the model is in eval mode."""
    path = Path(path)
    if not path.exists():
        raise ModelFileError(f"model file {path} does not exist")
    header = _header_metadata(path)
    if header.get("format") != FORMAT:
        raise ModelFileError(f"model file {path} has format {header.get('format')!r}, need {FORMAT!r}")
    if "ensemble" in header:
        raise ModelFileError(f"model file {path} is an ensemble of task functions, not one: open it with open_runner")
    arch = header["architecture"]
    model = TaskFunction(**arch)
    dev = resolve_device(device)
    try:
        state = load_file(str(path), device="cpu")
    except (OSError, SafetensorError) as e:
        raise ModelFileError(f"model file {path} is unreadable: {e}") from e
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise ModelFileError(f"model file {path} does not match its architecture {arch}: {e}") from e
    model.to(dev).eval()
    meta = read_metadata(path)
    meta["architecture"] = arch
    return model, meta


# ---------------------------------------------------------------------------- runner


def _goal_object(meta: Any, settings: PreprocessSettings) -> tuple[str, float, Any] | None:
    """(rule, goal pixel count, colour) from a model's ``goal_object`` sidecar entry (tools.train), or None."""
    if meta is None:
        return None
    try:
        rule, goal_px = meta["rule"], float(meta["goal_px"])
        rgb = tuple(float(c) for c in meta["rgb"]) if rule == "colour" else None
    except (KeyError, TypeError, ValueError) as e:
        raise ModelFileError(f"goal_object {meta!r} needs rule, goal_px (and rgb for the colour rule)") from e
    if rule not in ("focus", "colour") or not (goal_px > 0 and np.isfinite(goal_px)) or (rule == "focus" and not settings.focus):
        raise ModelFileError(f"goal_object {meta!r}: rule focus (with focus colours) or colour, goal_px > 0")
    return rule, goal_px, rgb


class TaskFunctionRunner:
    """Reward vectors for raw camera frames, with the model's own preprocess settings.

    ``reward(a, b)`` takes two full RGB uint8 frames (H, W, 3) and returns R(a -> b) as a
    float32 (d,) array. The ``*_prepped`` variants take frames already passed through
    ``prep`` (a reward service keeps a ring buffer of those and preps each frame once).
    """

    def __init__(self, model: TaskFunction, metadata: dict[str, Any], device: str | torch.device = "auto"):
        self.device = resolve_device(device)
        self.model = model.to(self.device).eval()
        self.metadata = metadata
        try:
            self.settings = PreprocessSettings.model_validate(metadata["input"])
        except KeyError as e:
            raise ModelFileError("model metadata has no 'input' preprocess settings") from e
        if (self.settings.channels, self.settings.size) != (model.in_channels, model.size):
            raise ModelFileError(
                f"input settings {self.settings} do not match the network "
                f"({model.in_channels} channels, {model.size} px)"
            )
        self.preprocess = Preprocess(self.settings)
        level = metadata.get("goal_level")
        self._goal_level = None
        if level is not None and model.input == "state":
            level = np.asarray(level, dtype=np.float32)
            if level.shape != (model.d,) or not np.all(np.isfinite(level)):
                raise ModelFileError(f"goal_level {metadata.get('goal_level')!r} must be {model.d} finite numbers")
            self._goal_level = level

        self._goal_object = _goal_object(metadata.get("goal_object"), self.settings)

    @classmethod
    def from_file(cls, path: str | os.PathLike, device: str | torch.device = "auto") -> TaskFunctionRunner:
        model, meta = load_model(path, device=resolve_device(device))
        return cls(model, meta, device=device)

    @property
    def d(self) -> int:
        return self.model.d

    @property
    def goal_level(self) -> np.ndarray | None:
        """The potential at the demos' goal frames (tools.train: the median over each demo's last
        frames), or None for a model without one (the change input, or trained before it existed)."""
        return self._goal_level

    def prep(self, frame_rgb: np.ndarray) -> np.ndarray:
        return self.preprocess.prep(frame_rgb)

    @property
    def sees_object(self) -> bool:
        """Whether object_share_prepped can tell how much of the object this model's input shows."""
        return self._goal_object is not None

    def object_share_prepped(self, pb: np.ndarray) -> np.ndarray:
        """(N,) share of the object's goal-frame pixels that prepared frames (N, C, H, W) show: about 1
        with the object in view (more when nearer the camera), 0 when it left the input (the crop)."""
        if self._goal_object is None:
            raise ModelFileError("this task function does not know its object's pixels (retrain it with eyehand train)")
        rule, goal_px, key = self._goal_object
        masks = object_masks(pb, self.settings.focus) if rule == "focus" else colour_masks(pb, key)
        return masks.sum((1, 2)) / goal_px

    def reward(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return self.reward_prepped(self.prep(a), self.prep(b))

    def reward_prepped(self, pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
        return self.rewards_prepped(pa[None], pb[None])[0]

    def rewards(self, pairs: Iterable[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """Many raw frame pairs -> (N, d) float32."""
        pa, pb = [], []
        for a, b in pairs:
            pa.append(self.prep(a))
            pb.append(self.prep(b))
        if not pa:
            return np.zeros((0, self.d), np.float32)
        return self.rewards_prepped(np.stack(pa), np.stack(pb))

    @torch.inference_mode()
    def rewards_prepped(self, pa: np.ndarray, pb: np.ndarray, batch: int = 256) -> np.ndarray:
        """Prepared frames (N, C, H, W) a and b -> (N, d) float32 rewards of a -> b."""
        if pa.shape != pb.shape or pa.dtype != np.uint8 or pb.dtype != np.uint8:
            raise PreprocessError(f"frame pairs need equal uint8 shapes, got {pa.shape} {pa.dtype} and "
                                  f"{pb.shape} {pb.dtype}")
        out = []
        for i in range(0, len(pa), batch):
            a = torch.from_numpy(np.ascontiguousarray(pa[i : i + batch])).to(self.device)
            b = torch.from_numpy(np.ascontiguousarray(pb[i : i + batch])).to(self.device)
            out.append(self.model.pair(a, b).float().cpu().numpy())
        if not out:
            return np.zeros((0, self.d), np.float32)
        return np.concatenate(out).astype(np.float32, copy=False)

    @torch.inference_mode()
    def reward_and_goal_prepped(self, pa: np.ndarray, pb: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(R(a -> b), R(b -> goal)) for one pair of prepared frames; the second is None without a goal level.

        R(b -> goal) is what is left to gain from b: about 0 at the goal, near 1 far from it. It is
        the servo's evidence of being done and of which pose seen was best."""
        if self._goal_level is None:
            return self.reward_prepped(pa, pb), None
        if pa.shape != pb.shape or pa.dtype != np.uint8 or pb.dtype != np.uint8:
            raise PreprocessError(f"frame pairs need equal uint8 shapes, got {pa.shape} {pa.dtype} and "
                                  f"{pb.shape} {pb.dtype}")
        a = torch.from_numpy(np.ascontiguousarray(pa[None])).to(self.device)
        b = torch.from_numpy(np.ascontiguousarray(pb[None])).to(self.device)
        level = torch.from_numpy(self._goal_level).to(self.device)
        r, g = self.model.pair_and_goal(a, b, level)
        return r[0].float().cpu().numpy(), g[0].float().cpu().numpy()

    @torch.inference_mode()
    def potentials_prepped(self, pb: np.ndarray, batch: int = 256) -> np.ndarray:
        """State input: the potential W2 h(b) of prepared frames (N, C, H, W) -> (N, d) float32. Once
        per frame is enough: R(a -> b) = tanh(p(b) - p(a)) and R(b -> goal) = tanh(goal_level - p(b))."""
        out = [self.model.potential(torch.from_numpy(np.ascontiguousarray(pb[i : i + batch])).to(self.device))
               .float().cpu().numpy() for i in range(0, len(pb), batch)]
        return np.concatenate(out) if out else np.zeros((0, self.d), np.float32)

    def to_goal_prepped(self, pb: np.ndarray, batch: int = 256) -> np.ndarray:
        """R(b -> goal) for prepared frames (N, C, H, W) -> (N, d) float32; needs a goal level."""
        if self._goal_level is None:
            raise ModelFileError("this task function has no goal_level (retrain it with eyehand train)")
        return np.tanh(self._goal_level - self.potentials_prepped(pb, batch))

    def reward_from_potentials(self, pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
        """R(a -> b) from two frames' potentials_prepped rows (a reward service computes each once)."""
        return np.tanh(pb - pa)

    def gap_from_potential(self, pb: np.ndarray) -> np.ndarray | None:
        """R(b -> goal) from b's potential row; None without a goal level."""
        return None if self._goal_level is None else np.tanh(self._goal_level - pb)

    def level_gap_from_potential(self, pb: np.ndarray) -> np.ndarray | None:
        """goal level - potential(b), unsquashed (gap_from_potential is its tanh); None without a goal
        level. Far out tanh rounds to 1 and says nothing of how far; this keeps growing with the distance."""
        return None if self._goal_level is None else (self._goal_level - pb).astype(np.float32)


# ---------------------------------------------------------------------------- ensembles


class EnsembleRunner:
    """Several task functions of one camera, served as their mean: R(a -> b) and the goal gap are
    averaged over the members (each member keeps its own potential and goal level). Members must
    share their input settings, reward size and input kind, so every frame is prepared once. Two
    members trained with different goal-peak reaches beat either alone in closed loop, where two
    seeds of one recipe did not (reports/archive/taskfn11). The object share is the first member's."""

    def __init__(self, members: list[TaskFunctionRunner], metadata: dict[str, Any] | None = None):
        if len(members) < 2:
            raise ModelFileError(f"an ensemble needs at least 2 members, got {len(members)}")
        first = members[0]
        for m in members[1:]:
            if m.settings != first.settings or m.d != first.d or m.model.input != first.model.input:
                raise ModelFileError("ensemble members need the same input settings, reward size and input kind")
        if len({m._goal_level is None for m in members}) > 1:
            raise ModelFileError("ensemble members need a goal level each, or none")
        self.members = members
        self.model = first.model  # its kind (`input`) and size are every member's
        self.device = first.device
        self.settings, self.preprocess, self.d = first.settings, first.preprocess, first.d
        self.metadata = metadata if metadata is not None else first.metadata
        self._levels = None if first._goal_level is None else np.stack([m._goal_level for m in members])

    @property
    def goal_level(self) -> np.ndarray | None:
        """The members' goal levels (M, d): not None means R(b -> goal) is known."""
        return self._levels

    @property
    def sees_object(self) -> bool:
        return self.members[0].sees_object

    def prep(self, frame_rgb: np.ndarray) -> np.ndarray:
        return self.preprocess.prep(frame_rgb)

    def object_share_prepped(self, pb: np.ndarray) -> np.ndarray:
        return self.members[0].object_share_prepped(pb)

    def reward(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return self.reward_prepped(self.prep(a), self.prep(b))

    def reward_prepped(self, pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
        return self.rewards_prepped(pa[None], pb[None])[0]

    def rewards_prepped(self, pa: np.ndarray, pb: np.ndarray, batch: int = 256) -> np.ndarray:
        return np.mean([m.rewards_prepped(pa, pb, batch) for m in self.members], axis=0).astype(np.float32)

    def reward_and_goal_prepped(self, pa: np.ndarray, pb: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        parts = [m.reward_and_goal_prepped(pa, pb) for m in self.members]
        r = np.mean([r for r, _ in parts], axis=0).astype(np.float32)
        return r, None if self._levels is None else np.mean([g for _, g in parts], axis=0).astype(np.float32)

    def potentials_prepped(self, pb: np.ndarray, batch: int = 256) -> np.ndarray:
        """(N, M, d): each member's potential of each frame."""
        return np.stack([m.potentials_prepped(pb, batch) for m in self.members], axis=1)

    def to_goal_prepped(self, pb: np.ndarray, batch: int = 256) -> np.ndarray:
        if self._levels is None:
            raise ModelFileError("this ensemble has no goal levels (retrain it with eyehand train)")
        return np.mean([m.to_goal_prepped(pb, batch) for m in self.members], axis=0).astype(np.float32)

    def reward_from_potentials(self, pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
        return np.tanh(pb - pa).mean(axis=-2).astype(np.float32)

    def gap_from_potential(self, pb: np.ndarray) -> np.ndarray | None:
        return None if self._levels is None else np.tanh(self._levels - pb).mean(axis=-2).astype(np.float32)

    def level_gap_from_potential(self, pb: np.ndarray) -> np.ndarray | None:
        return None if self._levels is None else (self._levels - pb).mean(axis=-2).astype(np.float32)


Runner = TaskFunctionRunner | EnsembleRunner


def save_ensemble(path: str | os.PathLike, members: Sequence[tuple[TaskFunction, dict[str, Any]]],
                  metadata: dict[str, Any]) -> Path:
    """One model file holding several task functions of one camera (served as their mean, see
    EnsembleRunner): member i's tensors as ``m<i>.<name>``, its metadata (architecture included)
    under ``ensemble`` beside the file's own."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(metadata)
    meta["format"] = FORMAT
    meta["format_version"] = FORMAT_VERSION
    meta["torch_version"] = torch.__version__
    meta["ensemble"] = []
    tensors = {}
    for i, (model, member_meta) in enumerate(members):
        meta["ensemble"].append(dict(member_meta) | {"architecture": model.config()})
        tensors |= {f"m{i}.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    meta.setdefault("d", members[0][0].d)
    return _write(path, tensors, meta)


def open_runner(path: str | os.PathLike, device: str | torch.device = "auto") -> Runner:
    """The runner of a model file: one task function, or an ensemble file's mean."""
    path = Path(path)
    if not path.exists():
        raise ModelFileError(f"model file {path} does not exist")
    header = _header_metadata(path)
    if "ensemble" not in header:
        return TaskFunctionRunner.from_file(path, device=device)
    members_meta = header["ensemble"]
    if not isinstance(members_meta, list) or len(members_meta) < 2:
        raise ModelFileError(f"model file {path}: 'ensemble' must list at least 2 members")
    try:
        state = load_file(str(path), device="cpu")
    except (OSError, SafetensorError) as e:
        raise ModelFileError(f"model file {path} is unreadable: {e}") from e
    dev = resolve_device(device)
    members = []
    for i, member_meta in enumerate(members_meta):
        arch = member_meta.get("architecture") if isinstance(member_meta, dict) else None
        if not isinstance(arch, dict):
            raise ModelFileError(f"model file {path}: ensemble member {i} has no architecture")
        model = TaskFunction(**arch)
        prefix = f"m{i}."
        try:
            model.load_state_dict({k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)})
        except RuntimeError as e:
            raise ModelFileError(f"model file {path}: member {i} does not match its architecture {arch}: {e}") from e
        members.append(TaskFunctionRunner(model.to(dev).eval(), member_meta, device=dev))
    return EnsembleRunner(members, read_metadata(path))
