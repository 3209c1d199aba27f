"""Rendered "human" demonstrations: a hand (or a hand-held gripper copy) carries the task object
from varied starts to the goal while the robot is removed from the scene. Each demo is an mp4
(OpenCV mp4v) plus a JSON sidecar with per-frame ground truth."""

from __future__ import annotations

import json
import multiprocessing
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from tqdm import tqdm

from .cameras import CAMERAS, ERROR_IMAGE_SIZE, project
from .carriers import sample_hand_look
from .geom import mat_to_quat, quat_axis_angle, quat_mul
from .render import Renderer, render_on_one_core
from .scene import goal_positions, workspace_box
from .spec import HandLook, SceneSpec
from .tasks import TASKS, sample_start_offset, sample_start_rotation
from .trajectory import human_motion


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    if np.dot(q0, q1) < 0:
        q1 = -q1
    dot = float(np.clip(np.dot(q0, q1), -1.0, 1.0))
    if dot > 0.9995:
        q = q0 + s * (q1 - q0)
    else:
        th = np.arccos(dot)
        q = (np.sin((1 - s) * th) * q0 + np.sin(s * th) * q1) / np.sin(th)
    return q / np.linalg.norm(q)


def _start_and_orientations(task: str, goal_mat: np.ndarray, rng: np.random.Generator):
    """Start position (around the nominal goal, far enough in `main`) and start/goal quaternions."""
    t = TASKS[task]
    nominal = np.asarray(goal_positions(task)[0])
    goal_px = project(CAMERAS["main"], nominal)
    while True:
        start = nominal + sample_start_offset(t, rng)
        if np.linalg.norm(project(CAMERAS["main"], start) - goal_px) >= t.min_start_px:
            break
    if t.dof == 6:
        q_goal = mat_to_quat(goal_mat)
        q_start = quat_mul(sample_start_rotation(t, rng), q_goal)
    else:  # people hold objects roughly upright, turned a little differently each time
        q_goal = quat_mul(quat_axis_angle([0, 0, 1], np.radians(rng.uniform(-15, 15))),
                          quat_axis_angle(rng.normal(size=3), np.radians(rng.uniform(0, 5))))
        q_start = quat_mul(quat_axis_angle([0, 0, 1], np.radians(rng.uniform(-10, 10))), q_goal)
    return start, q_start, q_goal


CODECS = {"mp4": (".mp4", "mp4v"), "lossless": (".avi", "FFV1")}


def generate_demos(task: str, count: int, out_dir: str | Path, seed: int = 0,
                   carrier: Literal["hand", "gripper-tool"] = "hand",
                   hand_appearance: Literal["fixed", "varied"] = "varied", robot: str = "arm6",
                   camera: str | Sequence[str] = "main", fps: int = 30, size: int = 580,
                   variation: str | None = None, shadows: bool = False, max_frames: int = 150,
                   progress: bool = True, codec: Literal["mp4", "lossless"] = "mp4",
                   hide_carrier: bool = False, hide_scene: bool = False, jobs: int = 1) -> list[Path]:
    """Render `count` demonstrations; returns the main video paths (demo_XXX.mp4, plus
    demo_XXX_<cam>.mp4 for other cameras). Same arguments, same videos. codec "lossless" writes
    FFV1 .avi instead: no codec noise in the frame differences (live sim frames have none).
    hide_carrier: the hand (or tool) is painted gray in every frame (Renderer.render), as the sim
    camera paints the robot with --hide-carrier; the sidecar says so (carrier_hidden).
    hide_scene: everything but the task's object and target is painted gray (the hand too), as the
    sim camera's --hide-scene paints it; the sidecar says so (scene_hidden, and carrier_hidden).
    jobs: demos rendered in that many processes at once (software rendering uses one core each);
    demo i depends only on (seed, i), so the videos are the same for any jobs."""
    if carrier not in ("hand", "gripper-tool"):
        raise ValueError(f"carrier {carrier!r} must be 'hand' or 'gripper-tool'")
    if hand_appearance not in ("fixed", "varied"):
        raise ValueError(f"hand_appearance {hand_appearance!r} must be 'fixed' or 'varied'")
    if codec not in CODECS:
        raise ValueError(f"codec {codec!r} must be one of {sorted(CODECS)}")
    cams = [camera] if isinstance(camera, str) else list(camera)
    for c in cams:
        if c not in CAMERAS:
            raise ValueError(f"camera {c!r} is not one of {sorted(CAMERAS)}")
    if not 16 <= size <= 1280:
        raise ValueError(f"size {size} must be in [16, 1280]")
    if jobs < 1:
        raise ValueError(f"jobs {jobs} must be at least 1")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    job = _DemoJob(task=task, out=out, seed=seed, carrier=carrier, hand_appearance=hand_appearance, robot=robot,
                   cams=cams, fps=fps, size=size, variation=variation, shadows=shadows, max_frames=max_frames,
                   codec=codec, hide_carrier=hide_carrier, hide_scene=hide_scene)
    bar = tqdm(total=count, desc=f"demos {task}", disable=not progress, file=None)
    try:
        if jobs == 1 or count == 1:
            paths = []
            for i in range(count):
                paths.append(job.render(i))
                bar.update()
            return paths
        render_on_one_core()  # the jobs fill the cores already (the spawned workers inherit it)
        # spawn, not fork: a forked child would share the parent's threads' locks (tqdm, OpenGL)
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(jobs, count), mp_context=ctx) as pool:
            futures = [pool.submit(job.render, i) for i in range(count)]
            for f in as_completed(futures):
                f.result()  # a failed demo raises here, naming its error
                bar.update()
            return [f.result() for f in futures]
    finally:
        bar.close()


@dataclass(frozen=True)
class _DemoJob:
    """Everything one demo needs but its index (picklable, for the process pool)."""

    task: str
    out: Path
    seed: int
    carrier: str
    hand_appearance: str
    robot: str
    cams: list[str]
    fps: int
    size: int
    variation: str | None
    shadows: bool
    max_frames: int
    codec: str
    hide_carrier: bool
    hide_scene: bool

    def render(self, i: int) -> Path:
        """Render demo i (video per camera and sidecar); returns the main video's path."""
        task, out, size, cams = self.task, self.out, self.size, self.cams
        ext, fourcc = CODECS[self.codec]
        rng = np.random.default_rng([self.seed, i])
        look = sample_hand_look(rng) if self.hand_appearance == "varied" else HandLook()
        spec = SceneSpec(robot=self.robot, task=task, variation=self.variation, seed=self.seed, carrier=self.carrier,
                         hand=look)
        renderer = Renderer(spec, size, size, shadows=self.shadows)
        scene = renderer.scene
        start, q_start, q_goal = _start_and_orientations(task, scene.goal_mat, rng)
        motion = human_motion(start, scene.goal_pos, rng, fps=self.fps, max_frames=self.max_frames)
        writers = {}
        for c in cams:
            name = f"demo_{i:03d}{ext}" if c == cams[0] else f"demo_{i:03d}_{c}{ext}"
            writers[c] = (out / name, cv2.VideoWriter(str(out / name), cv2.VideoWriter_fourcc(*fourcc), self.fps,
                                                      (size, size)))
        frames = []
        for k, (p, prog) in enumerate(zip(motion.pos, motion.progress, strict=True)):
            quat = _slerp(q_start, q_goal, float(min(1.0, prog)))
            scene.set_carrier(scene.carrier_pose_for(p, quat), quat)
            err = scene.errors()
            rec = {"frame": k, "t": k / self.fps, "progress": float(prog), "object_pos": scene.object_pos.tolist(),
                   "error_px": err.pixel, "error_m": err.metric_m, "angle_deg": err.angle_deg, "object_px": {}}
            for c, (_, wr) in writers.items():
                wr.write(cv2.cvtColor(renderer.render(camera=c, hide_carrier=self.hide_carrier,
                                                      hide_scene=self.hide_scene), cv2.COLOR_RGB2BGR))
                rec["object_px"][c] = project(CAMERAS[c], scene.object_pos, size, size).tolist()
            frames.append(rec)
        for _, wr in writers.values():
            wr.release()
        renderer.close()
        t = TASKS[task]
        side = {
            "task": task, "task_dof": t.dof, "variation": self.variation, "carrier": self.carrier,
            "hand_appearance": self.hand_appearance, "hand": look.model_dump(mode="json"), "robot": self.robot,
            "carrier_hidden": bool(self.hide_carrier or self.hide_scene), "scene_hidden": bool(self.hide_scene),
            "cameras": cams, "videos": {c: writers[c][0].name for c in cams}, "fps": self.fps, "size": size,
            "n_frames": len(frames), "seed": self.seed, "index": i, "spec": spec.model_dump(mode="json"),
            "workspace_box": {c: list(workspace_box(task, c, size)) for c in cams},
            "goal_pos": scene.goal_pos.tolist(),
            "goal_px": {c: project(CAMERAS[c], scene.goal_pos, size, size).tolist() for c in cams},
            "object_rgb": list(t.object_rgb), "target_rgb": list(t.target_rgb),
            "error_px_note": f"error_px is measured in a {ERROR_IMAGE_SIZE}x{ERROR_IMAGE_SIZE} main image; "
                             "object_px/goal_px/workspace_box are in this video's pixels",
            "frames": frames,
        }
        (out / f"demo_{i:03d}.json").write_text(json.dumps(side, indent=1))
        return writers[cams[0]][0]


def read_video(path: str | Path) -> list[np.ndarray]:
    """All frames of a video as RGB uint8 arrays."""
    cap = cv2.VideoCapture(str(path))
    frames = []
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    finally:
        cap.release()
    return frames


def contact_sheet(video: str | Path, out_png: str | Path, n: int = 12, cols: int = 4, tile: int = 240) -> Path:
    """A PNG grid of `n` evenly spaced frames of a video, each labelled with its index."""
    frames = read_video(video)
    if not frames:
        raise ValueError(f"{video}: no frames could be read")
    idx = np.unique(np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int))
    rows = int(np.ceil(len(idx) / cols))
    sheet = np.full((rows * tile, cols * tile, 3), 255, np.uint8)
    for j, k in enumerate(idx):
        img = cv2.resize(frames[k], (tile, tile), interpolation=cv2.INTER_AREA)
        cv2.putText(img, f"{k}", (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 0), 2, cv2.LINE_AA)
        r, c = divmod(j, cols)
        sheet[r * tile:(r + 1) * tile, c * tile:(c + 1) * tile] = img
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return out
