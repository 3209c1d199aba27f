"""The field check: where a task function's optimum lies, measured on exact robot renders.

The simulator puts the robot-carried object on a grid of places around the goal and renders
every camera; each place scores ``R(goal -> place)``, summed over the cameras' models. A task
function whose optimum is the goal scores every other place below the goal (below 0). Three
figures summarise it:

- ``max_offset_cm``: distance from the best-scoring place to the goal (0 when the goal wins);
- ``above_goal_share``: share of the grid that scores above the goal;
- ``toward_share``: share of seeded start poses where a small move toward the goal outscores
  the same move away from it (the direction the servo must find first).

The grid covers only places at or above the goal's height: below it the object would be inside
the target (stack_blocks' lower block, plug_in's socket), where no robot can put it. Beside the
grid, places along each camera's ray through the goal reach further out (``ray_m``): one camera
sees a move along its ray only as a change of size, so a false optimum of one view lies there,
often beyond the grid (servo runs ended 11-13 cm out along `main`'s ray, under 20 px in its image).
Closed-loop success decides; this check says *why* a loop stops where it stops, before any trial.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")


ROUNDING = 1e-5
"""Scores within this of the goal's 0 are ties: a network's float32 output is exact to about 1e-6."""


@dataclass(frozen=True)
class FieldGrid:
    """Places around the goal: x, y in [-half, +half], z in [0, +half] (metres, `points` per axis in x, y)."""

    half_m: float = 0.06
    points: int = 9
    ray_m: float = 0.15
    """Places along each camera's ray through the goal reach this far either way (0: none)."""

    def offsets(self) -> np.ndarray:
        xy = np.linspace(-self.half_m, self.half_m, self.points)
        z = xy[xy >= -1e-9]
        return np.array([(x, y, h) for x in xy for y in xy for h in z])

    @property
    def spacing_m(self) -> float:
        return 2 * self.half_m / (self.points - 1)


@dataclass
class FieldViews:
    """What the field check scores: every camera's prepared frame of the robot-carried object at the
    goal, at each reachable place (``offsets`` from the goal, metres), and at each seeded start with
    a step toward the goal and one away (``a``, ``fwd``, ``back``; starts whose steps the IK reached)."""

    offsets: np.ndarray
    goal: dict[str, np.ndarray]
    views: dict[str, np.ndarray]
    a: dict[str, np.ndarray]
    fwd: dict[str, np.ndarray]
    back: dict[str, np.ndarray]


def field_cache_dir() -> Path:
    """Where rendered field views are kept ($EYEHAND_CACHE/field or ~/.cache/eyehand/field)."""
    env = os.environ.get("EYEHAND_CACHE")
    return (Path(env) if env else Path.home() / ".cache" / "eyehand") / "field"


def field_check(runners: Mapping, task: str | None = None, robot: str = "arm6", grid: FieldGrid | None = None,
                starts: int = 10, step_m: float = 0.01, seed: int = 0, keep_grid: bool = False,
                variation: str | None = None, cache_dir: Path | None = None) -> dict:
    """Field figures of one task function per camera (``runners``: camera name -> TaskFunctionRunner).

    Returns a JSON-ready dict; with keep_grid also the offsets and scores of every place
    (``grid_offsets_m``, ``grid_scores``) for plotting. With ``cache_dir`` the rendered views are
    kept there: they depend on the scene and the models' input settings, not on the weights, so
    every later model with the same input is checked without rendering (most of the check's time)."""
    if not runners:
        raise ValueError("field_check needs at least one camera's task function")
    grid = grid or FieldGrid()
    first = next(iter(runners.values()))
    task = task or first.metadata.get("task", "stack_blocks")
    cams = list(runners)
    v = field_views(runners, task, robot, grid, starts, step_m, seed, variation, cache_dir)

    sets = {"goal": {c: v.goal[c][None] for c in cams}, "views": v.views, "a": v.a, "fwd": v.fwd, "back": v.back}
    state = all(r.model.input == "state" for r in runners.values())
    # state input: each frame's potential once, R(a -> b) = tanh(p(b) - p(a)) (a pass over each pair's
    # two frames cost the check as much again as the grid has places)
    pot = {k: {c: runners[c].potentials_prepped(f[c]) for c in cams} for k, f in sets.items()} if state else None

    def score(frm: str, to: str) -> np.ndarray:
        """The cameras' summed mean reward R(a -> b) of the frame sets' rows (a one-row set: its frame to each)."""
        total = 0.0
        for c in cams:
            if state:
                r = runners[c].reward_from_potentials(pot[frm][c], pot[to][c])
            else:
                a, b = sets[frm][c], sets[to][c]
                r = runners[c].rewards_prepped(np.repeat(a, len(b), 0) if len(a) == 1 < len(b) else a, b)
            total = total + r.mean(1)
        return np.asarray(total)

    offsets = v.offsets
    scores = score("goal", "views")
    best = int(np.argmax(scores))
    # The goal itself scores 0 (R(a -> a) = 0): it wins unless some place scores above it by more than
    # float32 rounding (the goal's potential, computed in a batch of its own, differs in the last bits).
    at_goal = scores[best] <= ROUNDING
    best_off = np.zeros(3) if at_goal else offsets[best]

    # The goal gap R(x -> goal) (models with a goal level): near 0 for the robot at the goal, and
    # no place 2 cm or more away may come as near, or the servo's `converged` is not the goal's.
    gap = None
    if all(getattr(r, "goal_level", None) is not None for r in runners.values()):
        # each frame's potential once; the gap R(x -> goal) is its tanh'd distance to the goal level
        pot = pot or {k: {c: runners[c].potentials_prepped(sets[k][c]) for c in cams} for k in ("goal", "views", "a")}
        gap_here = {c: float(runners[c].gap_from_potential(pot["goal"][c]).mean()) for c in cams}
        view_gaps = np.max([runners[c].gap_from_potential(pot["views"][c]).mean(1) for c in cams], axis=0)
        far = np.linalg.norm(offsets, axis=1) >= 0.02 - 1e-9
        gap = {"at_goal": gap_here, "min_2cm_out": float(view_gaps[far].min()) if far.any() else None}

        # The same unsquashed, as the potential signal's error: each view's norm of goal level - potential
        # (its `converged` needs the goal's within the controller's tolerance and every far place's beyond)
        def level_norms(c: str, potentials: np.ndarray) -> np.ndarray:
            return np.linalg.norm(runners[c].level_gap_from_potential(potentials), axis=1)

        far_levels = np.max([level_norms(c, pot["views"][c]) for c in cams], axis=0)
        starts = [level_norms(c, pot["a"][c]) for c in cams] if len(v.a[cams[0]]) else None
        gap["level"] = {"at_goal": {c: float(level_norms(c, pot["goal"][c])[0]) for c in cams},
                        "min_2cm_out": float(far_levels[far].min()) if far.any() else None,
                        "starts_median": None if starts is None else float(np.median(np.max(starts, axis=0)))}

    n = len(v.a[cams[0]])
    moves = [[float(f), float(b)] for f, b in zip(score("a", "fwd"), score("a", "back"), strict=True)] if n else []
    toward_wins = [f > b for f, b in moves]
    out = {
        "task": task,
        "robot": robot,
        "cameras": cams,
        "grid": {"half_cm": grid.half_m * 100, "spacing_cm": grid.spacing_m * 100, "ray_cm": grid.ray_m * 100,
                 "places": len(offsets)},
        "max_offset_cm": float(np.linalg.norm(best_off) * 100),
        "max_at_cm": [float(x * 100) for x in best_off],
        "max_score": float(max(scores[best], 0.0)),
        "above_goal_share": float(np.mean(scores > ROUNDING)),
        "toward_share": float(np.mean(toward_wins)) if toward_wins else None,
        "starts": len(toward_wins),
        "step_cm": step_m * 100,
        "goal_gap": gap,
    }
    if keep_grid:
        out["grid_offsets_m"] = offsets.tolist()
        out["grid_scores"] = scores.tolist()
        out["moves"] = moves
    return out


def field_views(runners: Mapping, task: str, robot: str, grid: FieldGrid, starts: int, step_m: float, seed: int,
                variation: str | None, cache_dir: Path | None = None) -> FieldViews:
    """The prepared views the check scores, from ``cache_dir`` where an earlier check rendered them."""
    cams = list(runners)
    files = {c: _cache_file(cache_dir, runners, c, task, robot, grid, starts, step_m, seed, variation)
             for c in cams} if cache_dir else {}
    if files and all(f is not None and f.exists() for f in files.values()):
        try:
            return _load_views(files)
        except (OSError, ValueError, KeyError, EOFError):  # a damaged file is rendered again
            pass
    v = _render_views(runners, task, robot, grid, starts, step_m, seed, variation)
    for c, f in files.items():
        if f is not None:
            _save_view(f, v, c)
    return v


def _cache_file(cache_dir: Path, runners: Mapping, cam: str, task, robot, grid: FieldGrid, starts, step_m, seed,
                variation) -> Path | None:
    """One camera's views: keyed by the scene, the grid, every camera of the check (the places along
    each camera's ray) and this camera's input settings; None for an input that is not a model's
    own preprocess (an oracle's prep, say), which settings do not describe."""
    from services.reward.preprocess import Preprocess
    from tools.provenance import code_hash, digest

    r = runners[cam]
    if not isinstance(getattr(r, "preprocess", None), Preprocess):
        return None
    ident = {"task": task, "robot": robot, "variation": variation, "grid": [grid.half_m, grid.points, grid.ray_m],
             "starts": starts, "step_m": step_m, "seed": seed, "cameras": list(runners), "camera": cam,
             "source": list(r.metadata.get("source_size") or (580, 580)), "input": r.settings.model_dump(mode="json"),
             "code": code_hash(("services/scene", "services/reward/preprocess.py", "tools/train/field.py"))}
    return Path(cache_dir) / f"{digest(ident, 20)}.npz"


def _save_view(path: Path, v: FieldViews, cam: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    np.savez_compressed(tmp, offsets=v.offsets, goal=v.goal[cam], views=v.views[cam], a=v.a[cam], fwd=v.fwd[cam],
                        back=v.back[cam])
    os.replace(tmp, path)  # whole or not at all, with checks running side by side


def _load_views(files: Mapping[str, Path]) -> FieldViews:
    parts = {c: np.load(f) for c, f in files.items()}
    offsets = next(iter(parts.values()))["offsets"]
    if any(p["offsets"].shape != offsets.shape for p in parts.values()):
        raise ValueError("field views of the cameras disagree")
    return FieldViews(offsets, *({c: p[k] for c, p in parts.items()} for k in ("goal", "views", "a", "fwd", "back")))


def _render_views(runners: Mapping, task: str, robot: str, grid: FieldGrid, starts: int, step_m: float, seed: int,
                  variation: str | None) -> FieldViews:
    from services.scene import CAMERAS, IKError, Renderer, SceneSpec, World

    first = next(iter(runners.values()))
    src = first.metadata.get("source_size") or (580, 580)
    spec = SceneSpec(robot=robot, task=task, seed=seed, variation=variation)
    world = World(spec)
    cams = list(runners)
    renderers = {c: Renderer(spec, width=int(src[0]), height=int(src[1])) for c in cams}
    try:
        def prepped(cam: str) -> np.ndarray:
            flags = runners[cam].settings.render_flags  # render as the model's camera would
            return runners[cam].prep(renderers[cam].render(world.snapshot(), cam, **flags))

        def views_at(position: np.ndarray, q0: np.ndarray) -> dict[str, np.ndarray] | None:
            try:
                q = world.solve_ik(position, q0=q0)
            except IKError:
                return None
            world.teleport(q)
            if np.linalg.norm(world.object_pos - position) > 2e-3:  # the IK stopped short: not this place
                return None
            return {c: prepped(c) for c in cams}

        goal_q = world.goal_q
        world.teleport(goal_q)
        goal_pos = world.object_pos.copy()
        goal_view = {c: prepped(c) for c in cams}
        ray_offsets = []
        if grid.ray_m > 0:
            steps = np.arange(-grid.ray_m, grid.ray_m + 1e-9, grid.spacing_m)
            for c in cams:
                ray = np.asarray(CAMERAS[c].pos) - goal_pos
                ray /= np.linalg.norm(ray)
                ray_offsets += [t * ray for t in steps if abs(t) > 1e-9 and t * ray[2] >= -1e-9]
        offsets, views = [], {c: [] for c in cams}
        for off in [*grid.offsets(), *ray_offsets]:
            v = views_at(goal_pos + off, goal_q)
            if v is None:
                continue
            offsets.append(off)
            for c in cams:
                views[c].append(v[c])
        at = {k: {c: [] for c in cams} for k in ("a", "fwd", "back")}
        for i in range(starts):
            q0 = world.reset(seed + i)
            start = world.object_pos.copy()
            a = {c: prepped(c) for c in cams}
            u = (goal_pos - start) / np.linalg.norm(goal_pos - start)
            fwd, back = views_at(start + step_m * u, q0), views_at(start - step_m * u, q0)
            world.teleport(q0)
            if fwd is None or back is None:
                continue
            for k, got in (("a", a), ("fwd", fwd), ("back", back)):
                for c in cams:
                    at[k][c].append(got[c])
    finally:
        for r in renderers.values():
            r.close()

    def stack(frames: list[np.ndarray], like: np.ndarray) -> np.ndarray:
        return np.stack(frames) if frames else np.zeros((0, *like.shape), like.dtype)

    return FieldViews(np.asarray(offsets).reshape(-1, 3), goal_view,
                      {c: stack(views[c], goal_view[c]) for c in cams},
                      *({c: stack(at[k][c], goal_view[c]) for c in cams} for k in ("a", "fwd", "back")))


def format_field(f: dict) -> str:
    cams = "+".join(f["cameras"])
    toward = "n/a" if f["toward_share"] is None else f"{f['toward_share']:.2f} of {f['starts']} starts"
    return (f"field check ({cams}, {f['grid']['places']} places, {f['grid']['spacing_cm']:.1f} cm apart): "
            f"maximum {f['max_offset_cm']:.1f} cm from the goal, {f['above_goal_share'] * 100:.1f}% of places "
            f"above the goal, {f['step_cm']:.0f} cm toward beats away on {toward}" + _format_gap(f.get("goal_gap")))


def _format_gap(gap: dict | None) -> str:
    if not gap:
        return ""
    at = ", ".join(f"{c} {v:+.2f}" for c, v in gap["at_goal"].items())
    out = "" if gap["min_2cm_out"] is None else f", at least {gap['min_2cm_out']:.2f} from 2 cm out"
    level = gap.get("level")
    if level:
        out += ("; level gap |goal level - potential| at the goal "
                + ", ".join(f"{c} {v:.2f}" for c, v in level["at_goal"].items())
                + ("" if level["min_2cm_out"] is None else f", at least {level['min_2cm_out']:.2f} from 2 cm out")
                + ("" if level["starts_median"] is None else f", {level['starts_median']:.2f} at the starts (median)"))
    return f"; goal gap R(x -> goal) at the goal {at}{out}"


def plot_field(f: dict, out, title: str = "") -> None:
    """Two slices of the field (needs keep_grid): the table plane at the goal's height, and the
    vertical plane through the goal along y (toward and away from the main camera)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    off = np.asarray(f["grid_offsets_m"]) * 100
    s = np.asarray(f["grid_scores"])
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.3))
    lim = max(float(np.max(np.abs(s))), 1e-3)
    for ax, (i, j, fixed, label) in zip(axes, [(0, 1, 2, "z = goal"), (1, 2, 0, "x = goal")], strict=True):
        sel = np.abs(off[:, fixed]) < 1e-6
        sc = ax.scatter(off[sel, i], off[sel, j], c=s[sel], cmap="coolwarm", vmin=-lim, vmax=lim, s=140,
                        marker="s")
        ax.scatter([0], [0], marker="*", s=260, c="gold", edgecolors="k", label="goal")
        m = f["max_at_cm"]
        ax.scatter([m[i]], [m[j]], marker="x", s=120, c="k", label="maximum")
        ax.set(xlabel="xyz"[i] + " (cm)", ylabel="xyz"[j] + " (cm)", title=f"{label}", aspect="equal")
        ax.legend(loc="lower right", fontsize=8)
        fig.colorbar(sc, ax=ax, shrink=0.8, label="R(goal -> place)")
    fig.suptitle(title or format_field(f), fontsize=9)  # places off both slices (the rays) only count in the figures
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
