import json
import pickle

import numpy as np
import pytest
import torch
from torch import nn

from services.reward.model import (
    ModelFileError,
    SpatialSoftArgmax,
    TaskFunction,
    TaskFunctionRunner,
    load_model,
    negate_change,
    save_model,
    sidecar_path,
)
from services.reward.preprocess import Preprocess, PreprocessSettings


def changes(n=6, c=3, size=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (n, c, size, size), dtype=torch.uint8, generator=g)


def test_output_shape_and_range():
    m = TaskFunction(3, 3, 32)
    out = m(changes())
    assert out.shape == (6, 3)
    assert out.abs().max() <= 1.0


def test_antisymmetric_zero_change_gives_exactly_zero():
    m = TaskFunction(3, 3, 32, antisymmetric=True)
    assert torch.equal(m(torch.zeros(2, 3, 32, 32, dtype=torch.uint8)), torch.zeros(2, 3))


def test_antisymmetric_reverse_change_negates_the_reward():
    m = TaskFunction(4, 1, 32, antisymmetric=True)
    ds = changes(c=1)
    torch.testing.assert_close(m(negate_change(ds)), -m(ds), atol=1e-6, rtol=0)


def test_state_input_scores_frame_pairs_antisymmetrically():
    m = TaskFunction(3, 3, 32, input="state", dropout=0.3).train()  # one dropout mask for both frames
    a, b = changes(seed=1), changes(seed=2)
    torch.manual_seed(0)
    r = m.pair(a, b)
    assert r.shape == (6, 3) and r.abs().max() <= 1.0
    m.eval()
    assert torch.equal(m.pair(a, a), torch.zeros(6, 3))
    torch.testing.assert_close(m.pair(b, a), -m.pair(a, b), atol=1e-6, rtol=0)
    with pytest.raises(TypeError, match="pair"):
        m(b - a)
    with pytest.raises(ValueError, match="frame shape"):
        m.pair(a[:, :1], b[:, :1])


@pytest.mark.parametrize("antisymmetric", [True, False])
def test_change_input_sees_only_what_changed(antisymmetric):
    """The ds network scores (b - a) mod 256: whatever both frames share is invisible, so the same
    change over another scene (both frames shifted by one image, mod 256) scores the same, and no
    change scores T(0) whatever the scene (0 for the antisymmetric network)."""
    torch.manual_seed(4)
    m = TaskFunction(3, 3, 32, antisymmetric=antisymmetric).eval()
    a, b, scene = changes(seed=1), changes(seed=2), changes(seed=3)
    shifted = [((x.to(torch.int16) + scene) % 256).to(torch.uint8) for x in (a, b)]  # wraps past 255 often
    with torch.no_grad():
        r = m.pair(a, b)
        torch.testing.assert_close(m.pair(*shifted), r, atol=1e-6, rtol=0)
        still = m.pair(a, a), m.pair(scene, scene)
    torch.testing.assert_close(still[0], still[1], atol=1e-6, rtol=0)
    assert r.abs().max() > 1e-3  # a real change scores something, so the equalities above say something
    if antisymmetric:
        assert torch.equal(still[0], torch.zeros(6, 3))


def test_state_input_reward_is_tanh_of_the_potential_difference():
    """T(a, b) = tanh(g(b) - g(a)) with g the network on one frame (its output bias cancels), so the
    rewards of a chain of moves add up in atanh to the reward of going straight: no loop pays."""
    torch.manual_seed(5)
    m = TaskFunction(3, 3, 32, input="state").eval()
    nn.init.normal_(m.fc2.bias, std=1.0)  # a bias the difference must cancel
    a, b, c = changes(seed=1), changes(seed=2), changes(seed=3)

    def g(x):  # the network on one frame, from its layers, bias included
        return m.fc2(torch.relu(m.fc1(m.embed(x.float().div(255.0)))))

    with torch.no_grad():
        torch.testing.assert_close(m.pair(a, b), torch.tanh(g(b) - g(a)), atol=1e-6, rtol=0)
        assert (g(b) - g(a)).abs().max() > 1e-3  # frames the network tells apart
        ab, bc, ac = (torch.atanh(m.pair(x, y).double()) for x, y in ((a, b), (b, c), (a, c)))
    torch.testing.assert_close(ab + bc, ac, atol=1e-6, rtol=0)


def test_soft_argmax_finds_where_a_blob_is_and_how_much_of_it():
    """Each channel's position is its peak's place in [-1, 1] (x right, y down) and its mass the mean
    activation: a blob at column 12, row 4 of a 17 x 17 map reads (0.5, -0.5), a bigger blob more mass."""
    layer = SpatialSoftArgmax(2)
    with torch.no_grad():
        layer.log_sharpness.fill_(4.0)  # sharp: the position is the blob's, not the map's mean
    x = torch.zeros(1, 2, 17, 17)
    x[0, 0, 4, 12] = 5.0
    x[0, 1, 10:13, 2:5] = 5.0  # 3 x 3 around row 11, column 3
    with torch.no_grad():
        out = layer(x)[0]
    torch.testing.assert_close(out[[0, 2]], torch.tensor([0.5, -0.5]), atol=1e-3, rtol=0)
    torch.testing.assert_close(out[[1, 3]], torch.tensor([-0.625, 0.375]), atol=1e-3, rtol=0)
    assert out[5] == pytest.approx(9 * out[4].item())


def test_keypoint_head_keeps_the_state_inputs_guarantees(tmp_path):
    """The keypoint head changes what g reads, not what a pair is: T(a, a) = 0, T(b, a) = -T(a, b),
    and the file round trip (old files, without a head, load as flat)."""
    torch.manual_seed(6)
    m = TaskFunction(3, 3, 64, input="state", head="keypoints").eval()
    a, b = changes(size=64, seed=1), changes(size=64, seed=2)
    with torch.no_grad():
        assert torch.equal(m.pair(a, a), torch.zeros(6, 3))
        torch.testing.assert_close(m.pair(b, a), -m.pair(a, b), atol=1e-6, rtol=0)
        assert m.pair(a, b).abs().max() > 1e-4
    path = save_model(tmp_path / "k.safetensors", m, _meta(size=64))
    m2, meta = load_model(path)
    assert meta["architecture"]["head"] == "keypoints"
    assert torch.equal(m2.pair(a, b), m.pair(a, b))
    with pytest.raises(ValueError, match="head"):
        TaskFunction(3, 3, 64, head="pooled")


def test_negate_change_matches_reverse_subtraction():
    a, b = changes(seed=1), changes(seed=2)
    assert torch.equal(negate_change(b - a), a - b)


def test_plain_network_is_not_antisymmetric():
    torch.manual_seed(0)
    m = TaskFunction(3, 3, 32, antisymmetric=False)
    assert m(torch.zeros(1, 3, 32, 32, dtype=torch.uint8)).abs().sum() > 0


def test_wrong_input_is_rejected():
    m = TaskFunction(3, 3, 32)
    with pytest.raises(TypeError, match="uint8"):
        m(torch.zeros(1, 3, 32, 32))
    with pytest.raises(ValueError, match="shape"):
        m(torch.zeros(1, 1, 32, 32, dtype=torch.uint8))


def _meta(size=32, colour="rgb"):
    return {"task": "stack_blocks", "input": PreprocessSettings(size=size, colour=colour).model_dump(mode="json")}


def test_save_load_round_trip_without_pickle(tmp_path, monkeypatch):
    torch.manual_seed(1)
    m = TaskFunction(3, 3, 32, antisymmetric=False, hidden=16)
    path = save_model(tmp_path / "m.safetensors", m, _meta() | {"epochs": 3})
    side = json.loads(sidecar_path(path).read_text())
    assert side["architecture"]["hidden"] == 16 and side["epochs"] == 3 and side["torch_version"]

    def no_pickle(*a, **k):
        raise AssertionError("loading must not unpickle")

    monkeypatch.setattr(pickle, "load", no_pickle)
    monkeypatch.setattr(pickle, "loads", no_pickle)
    monkeypatch.setattr(torch, "load", no_pickle)
    m2, meta = load_model(path)
    ds = changes()
    assert torch.equal(m.eval()(ds), m2(ds))
    assert meta["task"] == "stack_blocks" and not m2.antisymmetric


def test_model_file_alone_is_enough(tmp_path):
    path = save_model(tmp_path / "m.safetensors", TaskFunction(2, 1, 32), _meta(colour="gray"))
    sidecar_path(path).unlink()
    _, meta = load_model(path)
    assert meta["input"]["colour"] == "gray" and meta["d"] == 2


def test_missing_or_foreign_files_raise(tmp_path):
    with pytest.raises(ModelFileError, match="does not exist"):
        load_model(tmp_path / "nope.safetensors")
    from safetensors.torch import save_file

    save_file({"w": torch.zeros(2)}, str(tmp_path / "other.safetensors"))
    with pytest.raises(ModelFileError, match="no eyehand metadata"):
        load_model(tmp_path / "other.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"not a model")
    with pytest.raises(ModelFileError):
        load_model(tmp_path / "junk.safetensors")


def test_runner_rewards_raw_frames(tmp_path):
    torch.manual_seed(2)
    path = save_model(tmp_path / "m.safetensors", TaskFunction(3, 3, 32), _meta())
    runner = TaskFunctionRunner.from_file(path, device="cpu")
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (90, 120, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (90, 120, 3), dtype=np.uint8)
    r = runner.reward(a, b)
    assert r.shape == (3,) and r.dtype == np.float32
    assert np.array_equal(runner.reward(a, a), np.zeros(3, np.float32))
    np.testing.assert_allclose(runner.reward(b, a), -r, atol=1e-6)
    batch = runner.rewards([(a, b), (b, a), (a, a)])
    assert batch.shape == (3, 3)
    np.testing.assert_allclose(batch[0], r, atol=1e-6)
    pre = Preprocess(runner.settings)
    np.testing.assert_allclose(runner.reward_prepped(pre.prep(a), pre.prep(b)), r, atol=1e-6)


def test_runner_rejects_settings_that_do_not_match_the_network():
    with pytest.raises(ModelFileError, match="do not match"):
        TaskFunctionRunner(TaskFunction(3, 3, 32), _meta(size=64), device="cpu")


@pytest.mark.gpu
def test_runner_on_cuda(tmp_path):
    if not torch.cuda.is_available():
        pytest.skip("no CUDA")
    path = save_model(tmp_path / "m.safetensors", TaskFunction(3, 3, 32), _meta())
    cpu = TaskFunctionRunner.from_file(path, device="cpu")
    gpu = TaskFunctionRunner.from_file(path, device="cuda")
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    np.testing.assert_allclose(gpu.reward(a, b), cpu.reward(a, b), atol=1e-4)


def test_noise_floor_drops_small_changes_and_keeps_antisymmetry():
    import torch

    from services.reward.model import TaskFunction, drop_small_changes, negate_change

    ds = torch.tensor([0, 1, 4, 5, 128, 251, 252, 255], dtype=torch.uint8)  # 252 = -4, 251 = -5
    assert drop_small_changes(ds, 4).tolist() == [0, 0, 0, 5, 128, 251, 0, 0]
    torch.manual_seed(0)
    m = TaskFunction(d=3, in_channels=3, size=32, noise_floor=4).eval()
    x = torch.randint(0, 256, (4, 3, 32, 32), dtype=torch.uint8)
    assert torch.allclose(m(negate_change(x)), -m(x), atol=1e-6)
    small = torch.randint(0, 5, (2, 3, 32, 32), dtype=torch.uint8)  # codec-noise-sized changes only
    assert torch.equal(m(small), torch.zeros(2, 3))


def test_goal_gap_is_the_reward_of_going_to_the_goal_level(tmp_path):
    """R(b -> goal) = tanh(goal_level - potential(b)): 0 for a frame at the goal level, computed in the
    same pass as R(a -> b), and the reward service's runner refuses a level that does not fit."""
    torch.manual_seed(3)
    m = TaskFunction(3, 3, 32, input="state").eval()
    goal = changes(3, seed=5)
    with torch.no_grad():
        level = m.potential(goal).numpy()[1]  # frame 1 of the "goal frames" sits at the level
    path = save_model(tmp_path / "m.safetensors", m, _meta() | {"goal_level": level.tolist()})
    runner = TaskFunctionRunner.from_file(path, device="cpu")
    np.testing.assert_allclose(runner.goal_level, level, rtol=1e-6)
    pa, pb = changes(1, seed=1)[0].numpy(), goal[0].numpy()
    r, gap = runner.reward_and_goal_prepped(pa, pb)
    np.testing.assert_allclose(r, runner.reward_prepped(pa, pb), atol=1e-6)
    with torch.no_grad():
        expected = np.tanh(level - m.potential(goal[:1]).numpy()[0])
    np.testing.assert_allclose(gap, expected, atol=1e-5)
    np.testing.assert_allclose(runner.to_goal_prepped(goal.numpy()), np.tanh(level - m.potential(goal).detach().numpy()),
                               atol=1e-5)
    assert np.abs(runner.to_goal_prepped(goal[1:2].numpy())).max() < 1e-5  # at the level: nothing left to gain
    plain = TaskFunctionRunner(m, _meta(), device="cpu")  # trained before goal levels existed
    assert plain.goal_level is None and plain.reward_and_goal_prepped(pa, pb)[1] is None
    with pytest.raises(ModelFileError, match="goal_level"):
        plain.to_goal_prepped(goal.numpy())
    with pytest.raises(ModelFileError, match="3 finite numbers"):
        TaskFunctionRunner(m, _meta() | {"goal_level": [0.0, 1.0]}, device="cpu")
    with pytest.raises(TypeError, match="state-input"):
        TaskFunction(3, 3, 32).potential(goal)


@pytest.mark.parametrize("channels", [1, 3])
def test_network_input_is_the_frames_scaled_to_unit_range_channels_last(channels):
    from services.reward.model import _unit

    x = torch.randint(0, 256, (5, channels, 24, 24), dtype=torch.uint8)
    u = _unit(x)
    assert torch.equal(u, x.float() / 255.0)  # the same values, bit for bit
    assert u.is_contiguous(memory_format=torch.channels_last)
    assert torch.equal(_unit(x[:, :, 2:20, 2:20]), x[:, :, 2:20, 2:20].float() / 255.0)  # a strided view
