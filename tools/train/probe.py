"""Robot-side diagnostic: the reward of small moves of the robot-carried object (the depth cue).

Demos show a hand or a gripper copy; the servo loop shows the robot's gripper. This probe puts
the robot (simulated, services.scene) at seeded start poses and asks the model for the reward
of a small step of the carried object in four directions:

toward   straight toward the goal in 3D
ray      along the camera ray through the object, in the sense that brings it closer to the
         goal: almost no pixel motion, only depth and size change (the cue that reversed for
         bare-hand models: a step toward the goal along the ray scored about -1)
image    the part of "toward" perpendicular to the ray (mostly pixel motion)
away     straight away from the goal

A useful task function rewards toward/ray/image positively and away negatively. As with all
offline figures, closed-loop success decides; this says *why* a loop may fail.
"""

from __future__ import annotations

import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

DIRECTIONS = ("toward", "ray", "image", "away")


def robot_probe(
    runner,
    task: str | None = None,
    robot: str = "arm6",
    starts: int = 5,
    step_m: float = 0.01,
    seed: int = 0,
    camera: str = "main",
) -> dict:
    """Share of positive reward and mean reward per direction over `starts` seeded start poses."""
    from services.scene import CAMERAS, IKError, Renderer, SceneSpec, World

    task = task or runner.metadata.get("task", "stack_blocks")
    spec = SceneSpec(robot=robot, task=task, seed=seed)
    world = World(spec)
    src = runner.metadata.get("source_size") or (580, 580)
    rewards: dict[str, list[float]] = {k: [] for k in DIRECTIONS}
    cam_pos = np.asarray(CAMERAS[camera].pos)
    with Renderer(spec, width=int(src[0]), height=int(src[1])) as ren:
        for i in range(starts):
            q0 = world.reset(seed + i)
            a = ren.render(world.snapshot(), camera, **runner.settings.render_flags)
            obj, goal = world.object_pos, world.goal_pos
            u = (goal - obj) / np.linalg.norm(goal - obj)
            ray = (obj - cam_pos) / np.linalg.norm(obj - cam_pos)
            along = np.sign(u @ ray) or 1.0
            perp = u - (u @ ray) * ray
            dirs = {"toward": u, "ray": along * ray, "image": perp / np.linalg.norm(perp), "away": -u}
            for name, d in dirs.items():
                try:
                    q = world.solve_ik(obj + step_m * d, q0=q0)
                except IKError:
                    continue
                world.teleport(q)
                b = ren.render(world.snapshot(), camera, **runner.settings.render_flags)
                rewards[name].append(float(runner.reward(a, b).mean()))
                world.teleport(q0)
    out: dict = {"starts": starts, "step_m": step_m, "robot": robot, "task": task, "camera": camera}
    for name, vals in rewards.items():
        arr = np.asarray(vals)
        out[name] = {
            "n": len(arr),
            "positive_share": float(np.mean(arr > 0)) if len(arr) else None,
            "mean_reward": float(np.mean(arr)) if len(arr) else None,
        }
    return out


def format_probe(p: dict) -> str:
    parts = []
    for name in DIRECTIONS:
        d = p[name]
        if d["n"]:
            parts.append(f"{name} R>0 {d['positive_share']:.2f} (mean {d['mean_reward']:+.2f})")
    return f"robot probe ({p['robot']}, {p['starts']} starts, {p['step_m'] * 100:.0f} cm steps): " + " | ".join(parts)
