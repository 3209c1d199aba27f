"""Ensembles of task functions: the mean of the members, one model file, served like one model."""

import numpy as np
import pytest
import torch

from schemas import RewardPairQuery
from services.reward.engine import RewardEngine
from services.reward.model import (
    EnsembleRunner,
    ModelFileError,
    TaskFunction,
    TaskFunctionRunner,
    load_model,
    open_runner,
    save_ensemble,
    save_model,
)
from services.reward.preprocess import PreprocessSettings


def member(seed: int, size: int = 32, level=(0.3, -0.1, 0.2)) -> TaskFunctionRunner:
    torch.manual_seed(seed)
    meta = {"task": "stack_blocks", "input": PreprocessSettings(size=size).model_dump(mode="json"),
            "goal_level": list(level)}
    return TaskFunctionRunner(TaskFunction(3, 3, size, input="state"), meta, device="cpu")


def frames(n: int, size: int = 32, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return tuple(rng.integers(0, 256, (n, 3, size, size), dtype=np.uint8) for _ in range(2))


def test_an_ensemble_is_the_mean_of_its_members_every_way_it_is_asked():
    a, b = member(1), member(2, level=(0.0, 0.4, -0.3))
    ens = EnsembleRunner([a, b])
    pa, pb = frames(4)
    mean = lambda f: (f(a) + f(b)) / 2  # noqa: E731
    np.testing.assert_allclose(ens.rewards_prepped(pa, pb), mean(lambda m: m.rewards_prepped(pa, pb)), atol=1e-6)
    np.testing.assert_allclose(ens.to_goal_prepped(pb), mean(lambda m: m.to_goal_prepped(pb)), atol=1e-6)
    r, gap = ens.reward_and_goal_prepped(pa[0], pb[0])
    np.testing.assert_allclose(r, mean(lambda m: m.reward_and_goal_prepped(pa[0], pb[0])[0]), atol=1e-6)
    np.testing.assert_allclose(gap, mean(lambda m: m.to_goal_prepped(pb[:1])[0]), atol=1e-6)
    # what a reward service computes once per frame, then combines per query
    p_a, p_b = ens.potentials_prepped(pa), ens.potentials_prepped(pb)
    assert p_a.shape == (4, 2, 3)
    np.testing.assert_allclose(ens.reward_from_potentials(p_a[0], p_b[0]), ens.rewards_prepped(pa[:1], pb[:1])[0], atol=1e-6)
    np.testing.assert_allclose(ens.gap_from_potential(p_b[0]), ens.to_goal_prepped(pb[:1])[0], atol=1e-6)
    # unsquashed: the mean of the members' goal level - potential (tanh of each gives their R(b -> goal))
    np.testing.assert_allclose(ens.level_gap_from_potential(p_b[0]), (ens.goal_level - p_b[0]).mean(0), atol=1e-6)
    np.testing.assert_allclose(a.level_gap_from_potential(p_b[0, 0]), np.arctanh(a.gap_from_potential(p_b[0, 0])),
                               atol=1e-4)


def test_members_must_agree_on_input_and_goal_levels():
    with pytest.raises(ModelFileError, match="same input settings"):
        EnsembleRunner([member(1), member(3, size=40)])
    no_level = member(4)
    no_level._goal_level = None
    with pytest.raises(ModelFileError, match="goal level each"):
        EnsembleRunner([member(1), no_level])
    with pytest.raises(ModelFileError, match="at least 2"):
        EnsembleRunner([member(1)])


def test_an_ensemble_file_opens_as_the_same_mean_and_a_single_model_file_as_before(tmp_path):
    a, b = member(1), member(2, level=(0.0, 0.4, -0.3))
    path = save_ensemble(tmp_path / "main.safetensors", [(a.model, a.metadata), (b.model, b.metadata)],
                         {"task": "stack_blocks", "input": a.metadata["input"], "camera": "main"})
    opened = open_runner(path, device="cpu")
    assert isinstance(opened, EnsembleRunner) and opened.metadata["camera"] == "main"
    pa, pb = frames(3, seed=1)
    np.testing.assert_allclose(opened.rewards_prepped(pa, pb), EnsembleRunner([a, b]).rewards_prepped(pa, pb), atol=1e-6)
    with pytest.raises(ModelFileError, match="is an ensemble"):
        load_model(path)
    single = save_model(tmp_path / "one.safetensors", a.model, a.metadata)
    assert isinstance(open_runner(single, device="cpu"), TaskFunctionRunner)
    with pytest.raises(ModelFileError, match="does not exist"):
        open_runner(tmp_path / "none.safetensors")


def test_the_reward_engine_serves_an_ensemble_like_one_model():
    ens = EnsembleRunner([member(1), member(2, level=(0.0, 0.4, -0.3))])
    engine = RewardEngine({"main": ens})
    rng = np.random.default_rng(2)
    imgs = [rng.integers(0, 256, (40, 50, 3), dtype=np.uint8) for _ in range(2)]
    for seq, img in enumerate(imgs, start=1):
        engine.add_frame("main", seq, img)
    reply = engine.answer(RewardPairQuery(cameras=["main"], seq_a=[1], seq_b=[2]))
    assert reply.ok, reply.error
    pa, pb = ens.prep(imgs[0])[None], ens.prep(imgs[1])[None]
    np.testing.assert_allclose(reply.r, ens.rewards_prepped(pa, pb)[0], atol=1e-5)
    np.testing.assert_allclose(reply.to_goal, ens.to_goal_prepped(pb)[0], atol=1e-5)
    streamed = []
    engine.stream("main", 2, 1, streamed.append)
    assert len(streamed) == 1 and np.allclose(streamed[0], reply.r, atol=1e-5)
