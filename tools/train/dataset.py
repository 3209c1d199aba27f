"""Demonstrations as preprocessed frame stacks, read from videos or frame folders, cached.

(A little over 400 lines: the sidecar-driven defaults, crop, task, focus, occluders and carrier
hiding, are resolved here beside the reading they decide, one function each.)

A demo is an mp4/avi video or a folder of image files (sorted by name). The demo generator
writes ``demo_XXX.json`` beside ``demo_XXX.mp4``; it may carry the fixed workspace ``crop``
box and per-frame ``progress`` in [0, 1]. Real webcam videos have no sidecar: then progress
is the frame index scaled to [0, 1] and there is no crop unless given explicitly.

Preprocessed frames are cached as ``.npz`` keyed by the demo's content hash and the preprocess
settings, so re-training with unchanged inputs decodes nothing, and ``--resume`` can find the
samples of earlier demos by hash even where their files have moved.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from services.reward.preprocess import MIN_FOCUS_SATURATION, Preprocess, PreprocessSettings, saturation

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
CACHE_VERSION = 1


class DemoError(ValueError):
    """A demonstration cannot be found, decoded or is too short; names the path and the reason."""


@dataclass
class Demo:
    """One demonstration: prepared frames (N, C, H, W) uint8 and per-frame progress in [0, 1]."""

    name: str
    path: str
    sha256: str
    frames: np.ndarray
    progress: np.ndarray
    has_truth: bool
    """True when progress comes from a sidecar, False when it is the scaled frame index."""
    source_size: tuple[int, int] | None = None
    """(width, height) of the source frames."""
    sidecar: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frames)

    def record(self) -> dict[str, Any]:
        """What the model sidecar stores about this demo."""
        return {"name": self.name, "path": self.path, "sha256": self.sha256, "frames": len(self)}


def default_cache_dir() -> Path:
    env = os.environ.get("EYEHAND_CACHE")
    base = Path(env) if env else Path.home() / ".cache" / "eyehand"
    return base / "prep"


# ---------------------------------------------------------------------------- discovery


def find_demos(inputs: Iterable[str | os.PathLike]) -> list[Path]:
    """Expand CLI inputs: a video file, a frame folder, or a folder of videos / frame folders."""
    found: list[Path] = []
    for item in inputs:
        p = Path(item)
        if not p.exists():
            raise DemoError(f"demo {p} does not exist")
        if p.is_file():
            if p.suffix.lower() not in VIDEO_SUFFIXES:
                raise DemoError(f"demo {p} is not a video: use one of {', '.join(VIDEO_SUFFIXES)} or a frame folder")
            found.append(p)
            continue
        videos = sorted(
            c for c in p.iterdir()
            if c.is_file() and c.suffix.lower() in VIDEO_SUFFIXES and not is_secondary_view(c)
        )
        images = _images_in(p)
        subdirs = sorted(c for c in p.iterdir() if c.is_dir() and _images_in(c))
        if videos or subdirs:
            found.extend(videos)
            found.extend(subdirs)
        elif images:
            found.append(p)
        else:
            raise DemoError(f"folder {p} holds no videos and no image frames")
    seen: set[Path] = set()
    unique = []
    for f in found:
        r = f.resolve()
        if r not in seen:
            seen.add(r)
            unique.append(f)
    return unique


def _images_in(folder: Path) -> list[Path]:
    return sorted(c for c in folder.iterdir() if c.is_file() and c.suffix.lower() in IMAGE_SUFFIXES)


def sidecar_of(path: Path) -> dict[str, Any]:
    """The demo's JSON sidecar, with ``_camera`` set to the camera this video shows.

    ``demo_XXX.json`` beside ``demo_XXX.mp4`` (or ``<folder>.json`` for a frame folder); a
    second camera's ``demo_XXX_side.mp4`` shares ``demo_XXX.json``, which names it in ``videos``.
    """
    path = Path(path)
    own = path.with_suffix(".json") if path.is_file() else path.parent / (path.name + ".json")
    candidates = [own]
    if "_" in path.stem:
        candidates.append(path.with_name(path.stem.rsplit("_", 1)[0] + ".json"))
    for side_path in candidates:
        if not side_path.exists():
            continue
        try:
            data = json.loads(side_path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise DemoError(f"sidecar {side_path} is unreadable: {e}") from e
        if not isinstance(data, dict):
            continue
        videos = data.get("videos") if isinstance(data.get("videos"), dict) else {}
        if side_path == own:
            cams = data.get("cameras") or []
            data["_camera"] = next((c for c, v in videos.items() if v == path.name), cams[0] if cams else None)
            return data
        cam = next((c for c, v in videos.items() if v == path.name), None)
        if cam is not None:
            data["_camera"] = cam
            return data
    return {}


def is_secondary_view(path: Path) -> bool:
    """A second camera's video of a demo whose main video is elsewhere (skipped in folder scans)."""
    side = sidecar_of(path)
    cams = side.get("cameras") or []
    return bool(cams) and side.get("_camera") not in (None, cams[0])


def sidecar_crop(side: dict[str, Any]) -> tuple[int, int, int, int] | None:
    for key in ("crop", "workspace_box", "workspace_crop", "crop_box"):
        box = side.get(key)
        if box is None:
            continue
        if isinstance(box, dict) and not {"x0", "y0", "x1", "y1"} <= box.keys():
            box = box.get(side.get("_camera") or "main")  # per-camera boxes
            if box is None:
                continue
        if isinstance(box, dict):
            box = [box[k] for k in ("x0", "y0", "x1", "y1")]
        return tuple(int(round(v)) for v in box)  # type: ignore[return-value]
    return None


def sidecar_progress(side: dict[str, Any], n: int) -> np.ndarray | None:
    prog = side.get("progress")
    if prog is None and isinstance(side.get("frames"), list):
        frames = side["frames"]
        if frames and isinstance(frames[0], dict) and "progress" in frames[0]:
            prog = [f["progress"] for f in frames]
    if prog is None:
        return None
    arr = np.asarray(prog, dtype=np.float32)
    if arr.ndim != 1 or len(arr) < n:
        return None
    return arr[:n]


# ---------------------------------------------------------------------------- hashing, decoding


def content_hash(path: Path) -> str:
    h = hashlib.sha256()
    if path.is_file():
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    else:
        for img in _images_in(path):
            h.update(img.name.encode())
            h.update(hashlib.sha256(img.read_bytes()).digest())
    return h.hexdigest()


def iter_frames(path: Path) -> Iterator[np.ndarray]:
    """RGB uint8 frames of a video or a frame folder."""
    if path.is_dir():
        for img in _images_in(path):
            bgr = cv2.imread(str(img), cv2.IMREAD_COLOR)
            if bgr is None:
                raise DemoError(f"frame {img} cannot be decoded")
            yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise DemoError(f"video {path} cannot be opened by OpenCV")
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    finally:
        cap.release()


def settings_key(settings: PreprocessSettings) -> str:
    # The gap only decides which frames are paired, not how frames look: leave it out.
    spec = {"v": CACHE_VERSION, "size": settings.size, "colour": settings.colour, "crop": settings.crop}
    if settings.focus:  # only when set, so caches made before the option stay valid
        spec["focus"] = settings.focus
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:12]


def cache_file(cache_dir: Path, sha256: str, settings: PreprocessSettings) -> Path:
    return cache_dir / f"{sha256[:20]}-{settings_key(settings)}.npz"


def resolve_crop(paths: list[Path], use_crop: bool, explicit: tuple[int, int, int, int] | None):
    """The one crop box for all demos: explicit, else the sidecars' (which must agree), else None."""
    if not use_crop:
        return None
    if explicit is not None:
        return explicit
    boxes = {p: sidecar_crop(sidecar_of(p)) for p in paths}
    distinct = {b for b in boxes.values() if b is not None}
    if not distinct:
        return None
    if len(distinct) > 1:
        raise DemoError(f"demo sidecars disagree on the workspace crop ({sorted(distinct)}): pass --crop-box")
    missing = [str(p) for p, b in boxes.items() if b is None]
    if missing:
        raise DemoError(
            f"demos {missing} have no crop in a sidecar while others do: pass --crop-box or --no-crop"
        )
    return distinct.pop()


def resolve_task(paths: list[Path], explicit: str | None, notes: list[str]) -> str:
    """The task the model is for: explicit, else the one the demo sidecars name (they must agree), else
    stack_blocks with a note. An explicit task that the sidecars contradict is an error: the task decides
    the scene the model is checked and servoed in."""
    named = {p: sidecar_of(p).get("task") for p in paths}
    distinct = {t for t in named.values() if t}
    if explicit is not None:
        if distinct and distinct != {explicit}:
            raise DemoError(f"--task {explicit} but the demo sidecars name {sorted(distinct)}")
        return explicit
    if len(distinct) > 1:
        raise DemoError(f"demo sidecars name different tasks ({sorted(distinct)}): train one task per model")
    if distinct:
        return distinct.pop()
    notes.append("task: no demo sidecar names one, stored as stack_blocks (--task names it)")
    return "stack_blocks"


def parse_colour(text: str) -> tuple[float, float, float]:
    """'#rrggbb' (or 'rrggbb') -> RGB in 0..1."""
    h = text.strip().lstrip("#")
    if len(h) != 6 or any(c not in "0123456789abcdefABCDEF" for c in h):
        raise DemoError(f"colour {text!r} is invalid: use #rrggbb, e.g. #d91f1a")
    return tuple(int(h[i:i + 2], 16) / 255.0 for i in (0, 2, 4))  # type: ignore[return-value]


def _sidecar_colours(paths: list[Path]) -> set[tuple[tuple[float, float, float], ...]]:
    found = set()
    for p in paths:
        side = sidecar_of(p)
        found.add(tuple(tuple(float(c) for c in side[k]) for k in ("object_rgb", "target_rgb") if k in side))
    return found


def resolve_focus(paths: list[Path], focus: str | None, notes: list[str],
                  hidden: bool = False) -> tuple[tuple[float, float, float], ...]:
    """Focus colours: 'off' -> none; 'auto' -> the object and target colours the demo sidecars name
    (they must agree; colours too pale to pick out by hue are left out, with a note); else a
    comma-separated list of #rrggbb. None (the default) -> as 'auto' when every sidecar names the
    same object and target colours and all can be picked out, else none, with a note: webcam videos
    have no sidecar, and a target left out of view would leave the task function blind to it."""
    if focus == "off":
        return ()
    if focus is None and hidden:
        scene = resolve_scene_hidden(paths)
        notes.append("focus: off (the demos hide " + ("everything but the object and the target: object-centred "
                     "already" if scene else "their carrier, so whole frames show only the scene and the object; "
                     "--focus auto: object-centred as well") + ")")
        return ()
    if focus is None:
        found = _sidecar_colours(paths)
        colours = next(iter(found)) if len(found) == 1 else ()
        if len(colours) == 2 and all(saturation(c) >= MIN_FOCUS_SATURATION for c in colours):
            notes.append("focus: object-centred input, colours from the demo sidecars (--focus off: whole frames)")
            return colours
        notes.append("focus: off (the demos do not name two saturated object and target colours; "
                     "--focus '#rrggbb,#rrggbb' picks them)")
        return ()
    if focus != "auto":
        return tuple(parse_colour(c) for c in focus.split(",") if c.strip())
    found = _sidecar_colours(paths)
    if len(found) != 1 or not next(iter(found)):
        raise DemoError("--focus auto needs demo sidecars that all name the same object_rgb and target_rgb "
                        f"(found {sorted(found)}): pass the colours, e.g. --focus '#d91f1a,#1f52d9'")
    colours = []
    for rgb in next(iter(found)):
        if saturation(rgb) < MIN_FOCUS_SATURATION:
            notes.append(f"focus: colour {rgb} is too pale to pick out by hue, left out")
        else:
            colours.append(rgb)
    if not colours:
        raise DemoError("--focus auto: the sidecars' object and target colours are all too pale to pick out")
    return tuple(colours)


def resolve_erase(paths: list[Path], erase: int | None, focus: bool, notes: list[str], hidden: bool = False) -> int:
    """Occluder count: as given; None (the default) -> for bare-hand demos (every sidecar says carrier
    'hand') 4 when they hide their carrier (the robot's gray arm covers much more than a hand), 2 when
    object-centred; else 0. In the loop, occluders taught the hand models to ignore what covers the
    object but cost the gripper-tool models precision (reports/archive/taskfn11, reports/archive/carriers)."""
    if erase is not None:
        return erase
    if (focus or hidden) and paths and all(sidecar_of(p).get("carrier") == "hand" for p in paths):
        n = 4 if hidden else 2
        notes.append(f"erase: {n} occluders per sample ({'carrier-hidden' if hidden else 'object-centred'} "
                     "bare-hand demos; --erase 0: none)")
        return n
    return 0


HIDDEN_ERASE_SIZE = 0.35
"""Largest occluder side (share of the input side) for carrier-hidden demos: what the robot's gray
arm covers in a camera (reports/archive/taskfn11: plug_in)."""


def resolve_erase_size(size: float | None, hidden: bool, notes: list[str]) -> float | None:
    """As given; None -> HIDDEN_ERASE_SIZE for carrier-hidden demos, else None (the augmentation's own)."""
    if size is None and hidden:
        notes.append(f"erase size: occluders up to {HIDDEN_ERASE_SIZE} of the side (carrier-hidden demos)")
        return HIDDEN_ERASE_SIZE
    return size


GOAL_REACH = 0.35
HIDDEN_GOAL_REACH = 0.5
"""Goal-peak reach (share of the input side): carrier-hidden whole frames change little far from the
goal, so their goal peak's slopes reach further out, to where the servo starts (reports/archive/taskfn11: plug_in)."""


def resolve_goal_reach(reach: float | None, hidden: bool, notes: list[str]) -> float:
    """As given; None -> HIDDEN_GOAL_REACH for carrier-hidden demos, else GOAL_REACH."""
    if reach is not None:
        return reach
    if hidden:
        notes.append(f"goal reach: {HIDDEN_GOAL_REACH} of the side (carrier-hidden demos)")
        return HIDDEN_GOAL_REACH
    return GOAL_REACH


def resolve_carrier_hidden(paths: list[Path]) -> bool:
    """Whether the demos' frames hide their carrier (sidecar carrier_hidden): all do, or none. A mix
    is an error: one model cannot learn from frames where a hand counts and frames where it is gone."""
    hidden = {bool(sidecar_of(p).get("carrier_hidden", False)) for p in paths}
    if len(hidden) > 1:
        raise DemoError("some demos hide their carrier and some do not (sidecar carrier_hidden): "
                        "train on demos generated alike")
    return hidden == {True}


def resolve_scene_hidden(paths: list[Path]) -> bool:
    """Whether the demos' frames show only the task's object and target (sidecar scene_hidden): all do,
    or none (a mix is an error, as for carrier_hidden)."""
    hidden = {bool(sidecar_of(p).get("scene_hidden", False)) for p in paths}
    if len(hidden) > 1:
        raise DemoError("some demos hide their scene and some do not (sidecar scene_hidden): "
                        "train on demos generated alike")
    return hidden == {True}


def object_colour(paths: list[Path]) -> tuple[float, float, float] | None:
    """The object's colour the demo sidecars agree on (object_rgb), when it can be picked out by hue;
    else None."""
    found = {tuple(float(c) for c in sidecar_of(p)["object_rgb"]) for p in paths if "object_rgb" in sidecar_of(p)}
    rgb = found.pop() if len(found) == 1 else None
    return rgb if rgb is not None and saturation(rgb) >= MIN_FOCUS_SATURATION else None


def load_demo(
    path: Path, settings: PreprocessSettings, cache_dir: Path | None = None, sha256: str | None = None
) -> Demo:
    """Prepared frames of one demo, from the cache when the file and settings are unchanged."""
    path = Path(path)
    digest = sha256 or content_hash(path)
    side = sidecar_of(path)
    cached = cache_file(cache_dir, digest, settings) if cache_dir is not None else None
    frames = None
    source_size = None
    if cached is not None and cached.exists():
        try:
            with np.load(cached) as z:
                frames = z["frames"]
                source_size = tuple(int(v) for v in z["source_size"]) or None
        except (OSError, KeyError, ValueError):
            frames = None  # a damaged cache entry is rebuilt below
    if frames is None:
        prep = Preprocess(settings)
        out = []
        for rgb in iter_frames(path):
            source_size = (rgb.shape[1], rgb.shape[0])
            out.append(prep.prep(rgb))
        frames = np.stack(out) if out else np.zeros((0, *prep.shape), np.uint8)
        if cached is not None and len(frames):
            cached.parent.mkdir(parents=True, exist_ok=True)
            tmp = cached.with_name(cached.stem + ".tmp.npz")
            np.savez(tmp, frames=frames, source_size=np.asarray(source_size or (), np.int64))
            os.replace(tmp, cached)
    n = len(frames)
    if n < 2:
        raise DemoError(f"demo {path} has {n} frames: need at least 2")
    prog = sidecar_progress(side, n)
    has_truth = prog is not None
    if prog is None:
        prog = np.linspace(0.0, 1.0, n, dtype=np.float32)
    return Demo(
        name=path.stem if path.is_file() else path.name,
        path=str(path),
        sha256=digest,
        frames=frames,
        progress=prog,
        has_truth=has_truth,
        source_size=source_size,
        sidecar=side,
    )


def load_cached(sha256: str, settings: PreprocessSettings, cache_dir: Path, name: str, path: str) -> Demo | None:
    """A demo known only by hash (e.g. from a model sidecar) whose file is gone, if cached."""
    cached = cache_file(cache_dir, sha256, settings)
    if not cached.exists():
        return None
    with np.load(cached) as z:
        frames = z["frames"]
        src = tuple(int(v) for v in z["source_size"]) or None
    n = len(frames)
    return Demo(name=name, path=path, sha256=sha256, frames=frames,
                progress=np.linspace(0.0, 1.0, n, dtype=np.float32), has_truth=False, source_size=src)
