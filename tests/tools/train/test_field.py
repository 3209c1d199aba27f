"""The field check on real robot renders, with an oracle task function whose optimum is known."""

from types import SimpleNamespace

import numpy as np
import pytest

from services.reward.preprocess import PreprocessSettings
from tools.train.field import FieldGrid, field_check, format_field


class CentroidOracle:
    """Scores a frame by how close the red block's centroid is to a chosen pixel: its optimum is
    wherever the block shows at that pixel in this camera. A stand-in for a trained model with the
    same interface (prep, rewards_prepped, metadata, settings), so the check's arithmetic is what is tested.
    `input` "state" has the check score each frame's potential once, "change" every pair."""

    settings = PreprocessSettings()  # whole frames, the robot in view

    def __init__(self, aim_px, input="state"):
        self.aim = np.asarray(aim_px, float)
        self.metadata = {"task": "stack_blocks", "source_size": [580, 580]}
        self.model = SimpleNamespace(input=input)

    def prep(self, rgb):
        red = (rgb[..., 0] > 120) & (rgb[..., 1] < 70) & (rgb[..., 2] < 70)
        ys, xs = np.nonzero(red)
        c = np.array([xs.mean(), ys.mean()]) if len(xs) else np.array([1e4, 1e4])
        return c.astype(np.float32)[None, None, None, :]  # a (1, 1, 2) "prepared frame"

    goal_level = np.zeros(3)  # the potential's level at its optimum

    def _potential(self, p):
        return -np.linalg.norm(p.reshape(len(p), 2) - self.aim, axis=1) / 50.0

    def rewards_prepped(self, pa, pb):
        return np.repeat(np.tanh(self._potential(pb) - self._potential(pa))[:, None], 3, 1)

    def potentials_prepped(self, pb):
        return np.repeat(self._potential(pb)[:, None], 3, 1)

    def reward_from_potentials(self, pa, pb):
        return np.tanh(pb - pa)

    def gap_from_potential(self, p):
        return np.tanh(self.goal_level - p)

    def level_gap_from_potential(self, p):
        return self.goal_level - p


def _goal_px():
    from services.scene import Renderer, SceneSpec, World

    spec = SceneSpec(robot="arm6", task="stack_blocks", seed=0)
    world = World(spec)
    world.teleport(world.goal_q)
    with Renderer(spec) as ren:
        return {c: CentroidOracle((0, 0)).prep(ren.render(world.snapshot(), c)).reshape(2) for c in ("main", "left")}


@pytest.mark.slow
def test_field_check_finds_the_optimum_of_a_known_field():
    goal = _goal_px()
    grid = FieldGrid(half_m=0.04, points=5)
    right = field_check({c: CentroidOracle(goal[c]) for c in goal}, grid=grid, starts=3)
    assert right["max_offset_cm"] == 0.0 and right["above_goal_share"] == 0.0, right
    assert right["toward_share"] == 1.0 and right["starts"] == 3
    assert "maximum 0.0 cm from the goal" in format_field(right)
    gap = right["goal_gap"]  # R(x -> goal): nothing left at the goal, something from every place 2 cm out
    assert gap["at_goal"] == {"main": 0.0, "left": 0.0} and gap["min_2cm_out"] > 0.1, gap
    level = gap["level"]  # the same unsquashed, as the potential signal's error norm: it grows with the distance
    assert level["at_goal"] == {"main": 0.0, "left": 0.0}, level
    assert level["starts_median"] > level["min_2cm_out"] > np.arctanh(gap["min_2cm_out"]) - 1e-6, level
    assert "level gap |goal level - potential| at the goal main 0.00" in format_field(right)
    # aim 40 px to the right of the goal in both views: the optimum moves off the goal
    off = field_check({c: CentroidOracle(goal[c] + (40, 0)) for c in goal}, grid=grid, starts=3)
    assert off["max_offset_cm"] >= 2.0 and off["above_goal_share"] > 0.0, off
    g = off["goal_gap"]  # the goal is no longer where nothing is left: places 2 cm or more out have less
    assert min(g["at_goal"].values()) > 0.1 and g["min_2cm_out"] < min(g["at_goal"].values()), g
    # scoring every pair (a change-input model) finds the same field as scoring each frame once
    by_pairs = field_check({c: CentroidOracle(goal[c] + (40, 0), input="change") for c in goal}, grid=grid, starts=3)
    assert by_pairs["max_at_cm"] == off["max_at_cm"] and by_pairs["above_goal_share"] == off["above_goal_share"]
    assert by_pairs["toward_share"] == off["toward_share"], (by_pairs, off)


def _model_runner(seed: int, size: int = 32):
    import torch

    from services.reward.model import TaskFunction, TaskFunctionRunner

    torch.manual_seed(seed)
    meta = {"task": "stack_blocks", "input": PreprocessSettings(size=size).model_dump(mode="json"),
            "goal_level": [0.1, 0.0, -0.1]}
    return TaskFunctionRunner(TaskFunction(3, 3, size, input="state"), meta, device="cpu")


@pytest.mark.slow
def test_cached_views_give_the_same_figures_and_follow_the_input(tmp_path):
    grid = FieldGrid(half_m=0.03, points=3, ray_m=0.03)
    one, other = {"main": _model_runner(0)}, {"main": _model_runner(1)}
    fresh = field_check(one, grid=grid, starts=2, keep_grid=True)
    first = field_check(one, grid=grid, starts=2, keep_grid=True, cache_dir=tmp_path)
    assert first == fresh and len(list(tmp_path.glob("*.npz"))) == 1
    # other weights, same input: answered from the cache (nothing new rendered) with their own scores
    again = field_check(other, grid=grid, starts=2, keep_grid=True, cache_dir=tmp_path)
    assert again == field_check(other, grid=grid, starts=2, keep_grid=True)
    assert again["grid_scores"] != first["grid_scores"] and len(list(tmp_path.glob("*.npz"))) == 1
    # another input size, another camera set or a variation is rendered anew, not read from a stale view
    field_check({"main": _model_runner(0, size=40)}, grid=grid, starts=2, cache_dir=tmp_path)
    field_check({"main": _model_runner(0), "left": _model_runner(2)}, grid=grid, starts=2, cache_dir=tmp_path)
    field_check(one, grid=grid, starts=2, cache_dir=tmp_path, variation="background1")
    assert len(list(tmp_path.glob("*.npz"))) == 1 + 1 + 2 + 1
    # a damaged file is rendered again, not trusted
    for f in tmp_path.glob("*.npz"):
        f.write_bytes(b"not a zip")
    assert field_check(one, grid=grid, starts=2, keep_grid=True, cache_dir=tmp_path) == fresh
