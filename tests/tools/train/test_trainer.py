import json
import shutil

import pytest
from images import assert_picture

from services.reward.model import TaskFunctionRunner, load_model
from tools.train.trainer import TrainError, TrainSettings, train


def tiny(tmp_path, **kw):
    base = dict(size=32, gap=4, epochs=8, seed=1, batch_size=16, cache_dir=tmp_path / "cache", progress_bar=False,
                probe=False, field=False, ensemble=())
    return TrainSettings(**(base | kw))


def test_tiny_model_ranks_held_out_pairs_better_than_chance(square_demos, tmp_path):
    res = train(square_demos, tmp_path / "m.safetensors", tiny(tmp_path))
    m = res.metrics
    assert m["on"] == "held-out demos" and m["demos"] == 2
    assert m["rank_share"] > 0.6, m
    assert m["step_rank"]["8"] > 0.7, m
    assert m["kendall_direct"] > 0.2, m
    assert_picture(res.curve_path, 300, 200, min_colours=32)  # a drawn learning curve, not a blank canvas
    side = json.loads(res.sidecar_path.read_text())
    assert side["task"] == "square_to_goal" and side["d"] == 3  # the demos' own task, from their sidecars
    assert side["input"] == {"size": 32, "colour": "rgb", "crop": [8, 8, 56, 56], "gap": 4, "focus": [],
                             "carrier_hidden": False, "scene_hidden": False}
    assert side["objective"]["name"] == "ranking" and side["objective"]["antisymmetric"]
    assert len(side["data"]["train"]) == 4 and len(side["data"]["holdout"]) == 2
    assert all(len(r["sha256"]) == 64 for r in side["data"]["train"])
    assert side["training"]["epochs"] == 8 and len(side["history"]) == 8
    assert side["final_cost"] == pytest.approx(res.history[-1]["cost"])
    assert side["metrics"]["rank_share"] == pytest.approx(m["rank_share"])
    # the runner uses the model's own preprocess settings on raw 64 px frames
    runner = TaskFunctionRunner.from_file(res.model_path, device="cpu")
    assert runner.settings.crop == (8, 8, 56, 56)


def test_state_input_model_ranks_held_out_pairs_and_round_trips(square_demos, tmp_path):
    res = train(square_demos, tmp_path / "s.safetensors", tiny(tmp_path, input="state"))
    assert res.metrics["rank_share"] > 0.6, res.metrics
    model, meta = load_model(res.model_path)
    assert model.input == "state" and meta["objective"]["input"] == "state"
    runner = TaskFunctionRunner.from_file(res.model_path, device="cpu")
    import numpy as np

    frame = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    assert np.all(runner.reward(frame, frame) == 0)
    # The goal level: the median potential of every demo's last frames, so R(x -> goal) there has median 0
    # and the start frames have more left to gain.
    from tools.train.dataset import iter_frames

    assert len(meta["goal_level"]) == 3
    frames = [list(iter_frames(p)) for p in square_demos]
    last = runner.to_goal_prepped(np.stack([runner.prep(f) for fs in frames for f in fs[-3:]]))
    np.testing.assert_allclose(np.median(last, axis=0), 0.0, atol=1e-5)
    first = runner.to_goal_prepped(np.stack([runner.prep(fs[0]) for fs in frames]))
    assert np.median(first.mean(1)) > np.median(last.mean(1)) + 0.05, (first, last)
    with pytest.raises(TrainError, match="input"):
        train([], tmp_path / "t.safetensors", TrainSettings(resume=res.model_path, input="change",
                                                            cache_dir=tmp_path / "cache", progress_bar=False))


def test_paper_objective_is_the_plain_network_with_the_bound(square_demos, tmp_path):
    res = train(square_demos, tmp_path / "p.safetensors", tiny(tmp_path, objective="paper", epochs=2))
    model, meta = load_model(res.model_path)
    assert not model.antisymmetric and not meta["objective"]["progress"]
    assert meta["objective"]["bound"] == pytest.approx(14.5)
    assert all(h["cost"] <= 14.5 + 1e-6 for h in res.history)


def test_confidence_sets_sigma0(square_demos, tmp_path):
    s = tiny(tmp_path, objective="paper", confidence=0.9876, epochs=1)
    assert s.sigma0_sq == pytest.approx(0.16, rel=0.01)


def test_resume_adds_new_demos_and_continues(square_demos, tmp_path):
    first = train(square_demos[:3], tmp_path / "a.safetensors", tiny(tmp_path, epochs=2, holdout=0))
    assert first.metrics["on"] == "training demos"
    # an earlier demo whose file moved away still comes back from the cache by its hash
    moved = tmp_path / "moved"
    moved.mkdir()
    gone = shutil.move(str(square_demos[0]), moved / square_demos[0].name)
    try:
        res = train(square_demos[3:], tmp_path / "b.safetensors",
                    TrainSettings(resume=tmp_path / "a.safetensors", epochs=2, cache_dir=tmp_path / "cache",
                                  progress_bar=False, holdout=0, probe=False))
    finally:
        shutil.move(str(gone), square_demos[0])
    side = json.loads((tmp_path / "b.safetensors.json").read_text())
    assert len(side["data"]["train"]) == 6
    assert side["training"]["epochs_total"] == 4 and [h["epoch"] for h in side["history"]] == [1, 2, 3, 4]
    assert side["input"]["size"] == 32 and side["input"]["gap"] == 4
    assert "resumed" in res.notes[0]


def test_resume_refuses_other_input_settings(square_demos, tmp_path):
    train(square_demos[:2], tmp_path / "a.safetensors", tiny(tmp_path, epochs=1, holdout=0))
    with pytest.raises(TrainError, match="size=32"):
        train(square_demos[2:3], tmp_path / "b.safetensors",
              TrainSettings(resume=tmp_path / "a.safetensors", size=64, cache_dir=tmp_path / "cache", progress_bar=False))


def test_time_budget_stops_early(square_demos, tmp_path):
    res = train(square_demos, tmp_path / "t.safetensors", tiny(tmp_path, epochs=1000, time_budget=0.5))
    assert res.epochs < 1000 and any("time budget" in n for n in res.notes)


def test_no_demos_is_an_error(tmp_path):
    with pytest.raises(TrainError, match="no training demos"):
        train([], tmp_path / "x.safetensors", tiny(tmp_path))


def test_shift_rolls_every_view_of_a_sample_alike():
    import numpy as np
    import torch

    from tools.train.trainer import _shifter

    x = torch.arange(2 * 1 * 4 * 4, dtype=torch.uint8).reshape(2, 1, 4, 4)
    y = x + 100
    shift = _shifter(2, 1, np.random.default_rng(3))
    (a, a2), (b, b2) = shift((x, y)), shift((x[[1]], y[[1]]), np.array([False, True]))
    assert torch.equal(a[1], b[0]) and torch.equal(a2[1], b2[0])
    assert torch.equal(a2 - a, torch.full_like(a, 100))  # both frames of a pair move together
    assert not torch.equal(a, x)
    assert _shifter(2, 0, np.random.default_rng(0))((x, y))[0] is x


def test_augmented_dropout_training_runs(square_demos, tmp_path):
    res = train(square_demos, tmp_path / "a.safetensors", tiny(tmp_path, epochs=1, shift=2, dropout=0.2))
    model, meta = load_model(res.model_path)
    assert model.dropout == 0.2 and meta["training"]["shift"] == 2


def test_erasing_paints_the_same_boxes_into_both_frames_of_a_pair():
    import numpy as np
    import torch

    from tools.train.trainer import _shifter, _with_erasing

    a = torch.zeros(3, 3, 32, 32, dtype=torch.uint8)
    b = a + 7
    erase = _with_erasing(_shifter(3, 0, np.random.default_rng(0)), 3, 2, np.random.default_rng(1))
    ea, eb = erase((a, b))
    painted = (ea != 0).any(1)
    assert painted.any() and not painted.all()  # some pixels covered, not all
    diff = (eb.int() - ea.int()).permute(0, 2, 3, 1)  # (N, H, W, C)
    assert torch.all(diff[painted] == 0)  # the boxes are the same in a and b
    assert torch.all(diff[~painted] == 7)  # elsewhere the pair is untouched
    assert torch.equal(a, torch.zeros_like(a))  # the pool's frames are not modified in place


def test_occluding_erase_covers_only_the_object_with_the_focus_gray():
    import numpy as np
    import torch

    from services.reward.preprocess import FOCUS_FILL
    from tools.train.trainer import _with_erasing

    a = torch.full((4, 3, 64, 64), FOCUS_FILL, dtype=torch.uint8)
    a[:, 0, 20:30, 40:50] = 200  # the object, the rest is focus gray
    b = a.clone()
    oa, ob = _with_erasing(lambda pair, sel=None: pair, 4, 3, np.random.default_rng(0), occlude=True)((a, b))
    covered = (oa != a).any(1)
    assert covered.any() and torch.equal(oa, ob)
    ys, xs = torch.nonzero(covered.any(0), as_tuple=True)
    assert ys.min() >= 20 - 4 and ys.max() < 30 + 4 and xs.min() >= 40 - 4 and xs.max() < 50 + 4
    assert (oa[:, 0][covered] == FOCUS_FILL).all()


def test_independent_occluders_differ_between_the_frames_of_a_pair():
    import numpy as np
    import torch

    from services.reward.preprocess import FOCUS_FILL
    from tools.train.trainer import _with_erasing

    a = torch.full((4, 3, 64, 64), FOCUS_FILL, dtype=torch.uint8)
    a[:, 0, 20:30, 40:50] = 200
    b = a.clone()
    oa, ob = _with_erasing(lambda pair, sel=None: pair, 4, 3, np.random.default_rng(0), occlude=True,
                           independent=True)((a, b))
    ca, cb = (oa != a).any(1), (ob != b).any(1)
    assert ca.any() and cb.any() and not torch.equal(ca, cb)  # each frame has boxes of its own
    assert (oa[:, 0][ca] == FOCUS_FILL).all() and (ob[:, 0][cb] == FOCUS_FILL).all()


def test_carrier_hidden_demos_train_a_whole_frame_model_with_the_goal_peak(tmp_path):
    """Rendered plug_in demos with the hand hidden (its socket is white: focus cannot pick it out):
    the model learns from whole frames, finds the plug for the goal peak by its colour, and says
    in its input settings that it must be fed carrier-hidden frames."""
    from services.scene.demos import generate_demos

    paths = generate_demos("plug_in", 3, tmp_path / "demos", seed=0, size=96, max_frames=24, progress=False,
                           codec="lossless", hide_carrier=True)
    res = train(paths, tmp_path / "h.safetensors", tiny(tmp_path, input="state", epochs=1, holdout=0, away=1.0))
    _, meta = load_model(res.model_path)
    assert meta["input"]["carrier_hidden"] is True and meta["input"]["focus"] == []
    assert any("goal peak: the object's pixels by its colour" in n for n in meta["notes"]), meta["notes"]
    assert meta["training"]["erase"] == 4 and meta["training"]["erase_size"] == 0.35
    assert meta["objective"]["goal_reach"] == 0.5  # the carrier-hidden default reaches further out
    assert meta["objective"]["away"] == 0.0 and any("away negatives: off" in n for n in meta["notes"])
    runner = TaskFunctionRunner.from_file(res.model_path, device="cpu")
    assert runner.settings.carrier_hidden
    # the in-process rig renders what such a model's camera sends: the robot hidden
    from tools.eval.simrig import SimRig

    seen = []
    for runners in ({"main": runner}, {}):
        rig = SimRig(task="plug_in", seed=2, cameras=("main",), runners=runners, size=96)
        try:
            seen.append(rig.image(rig.capture(with_images=True)).astype(int))
        finally:
            rig.close()
    changed = (seen[0] != seen[1]).any(-1)
    assert changed.mean() > 0.01 and (seen[0][changed] == 128).all()


def test_scene_hidden_demos_train_an_object_centred_model_with_away_negatives(tmp_path):
    """Rendered plug_in demos with everything but the plug and the socket hidden: object-centred input
    without focus colours (the white socket stays), the focus defaults (2 small occluders, reach 0.35),
    and the away negatives, which whole frames cannot have."""
    from services.scene.demos import generate_demos

    paths = generate_demos("plug_in", 3, tmp_path / "demos", seed=0, size=96, max_frames=24, progress=False,
                           codec="lossless", hide_scene=True)
    res = train(paths, tmp_path / "h.safetensors", tiny(tmp_path, input="state", epochs=1, holdout=0, away=1.0,
                                                        away_gone=1.0))
    _, meta = load_model(res.model_path)
    assert meta["input"]["scene_hidden"] is True and meta["input"]["carrier_hidden"] is True
    assert meta["input"]["focus"] == []
    assert meta["training"]["erase"] == 2 and meta["training"]["erase_size"] is None
    assert meta["objective"]["goal_reach"] == 0.35
    assert meta["objective"]["away"] == 1.0 and meta["objective"]["away_gone"] == 1.0, meta["notes"]
    runner = TaskFunctionRunner.from_file(res.model_path, device="cpu")
    from tools.eval.simrig import SimRig

    rig = SimRig(task="plug_in", seed=2, cameras=("main",), runners={"main": runner}, size=96)
    try:
        img = rig.image(rig.capture(with_images=True)).astype(int)
    finally:
        rig.close()
    assert (img == 128).all(-1).mean() > 0.5  # the rig renders as the model's camera would: the scene hidden


def test_erase_size_bounds_the_occluders():
    import numpy as np
    import torch

    from services.reward.preprocess import FOCUS_FILL
    from tools.train.trainer import _with_erasing

    a = torch.full((64, 3, 64, 64), 200, dtype=torch.uint8)  # a whole frame: every pixel is kept
    widest = {}
    for share in (None, 0.4):
        oa, _ = _with_erasing(lambda pair, sel=None: pair, 64, 2, np.random.default_rng(0), occlude=True,
                              size_share=share)((a, a.clone()))
        covered = (oa == FOCUS_FILL).all(1)
        widest[share] = max(int(c.any(0).sum()) for c in covered)  # widest box row span per sample
    assert widest[None] <= 2 * (1 + 64 // 10) and widest[0.4] > 2 * (1 + 64 // 10)


def test_a_model_knows_how_much_of_its_object_the_input_shows(tmp_path):
    """Object-centred stack_blocks demos: the sidecar keeps the object's pixel count at the goal, and
    the runner measures the share a frame shows: about 1 at the goal, 0 with the block taken out."""
    import numpy as np

    from services.reward.preprocess import FOCUS_FILL, object_masks
    from services.scene.demos import generate_demos
    from tools.train.dataset import iter_frames

    paths = generate_demos("stack_blocks", 3, tmp_path / "demos", seed=0, size=96, max_frames=24, progress=False,
                           codec="lossless")
    res = train(paths, tmp_path / "o.safetensors", tiny(tmp_path, input="state", epochs=1, holdout=0, away=1.0))
    _, meta = load_model(res.model_path)
    assert meta["goal_object"]["rule"] == "focus" and meta["goal_object"]["goal_px"] > 5
    assert meta["objective"]["away"] == 1.0  # object-centred input: the away negatives applied
    runner = TaskFunctionRunner.from_file(res.model_path, device="cpu")
    assert runner.sees_object
    goal = np.stack([runner.prep(f) for p in paths for f in list(iter_frames(p))[-3:]])
    share = runner.object_share_prepped(goal)
    assert 0.7 <= np.median(share) <= 1.3, share
    gone = goal.copy()
    gone[np.broadcast_to(object_masks(goal, runner.settings.focus)[:, None], gone.shape)] = FOCUS_FILL
    assert runner.object_share_prepped(gone).max() < 0.05
    # a sidecar entry that cannot be read is named
    from services.reward.model import ModelFileError

    with pytest.raises(ModelFileError, match="goal_object"):
        TaskFunctionRunner(runner.model, {**meta, "goal_object": {"rule": "focus", "goal_px": -1}}, device="cpu")


def test_an_ensemble_trains_one_member_per_goal_reach_into_one_file(square_demos, tmp_path, monkeypatch):
    """Object-centred stack_blocks demos (where the goal peak applies): one member per reach in one
    file, the demos decoded and the training pool built once for both. Square demos (no goal peak,
    the reach would change nothing): one task function."""
    import numpy as np

    from services.reward.model import EnsembleRunner, open_runner
    from services.scene.demos import generate_demos
    from tools.train import trainer

    paths = generate_demos("stack_blocks", 3, tmp_path / "demos", seed=0, size=96, max_frames=24, progress=False,
                           codec="lossless")
    quick = dict(input="state", epochs=1, holdout=0)
    calls = {"_load_inputs": 0, "_training_pool": 0}

    def counted(name, real):  # the real function, its calls counted
        def call(*a, **kw):
            calls[name] += 1
            return real(*a, **kw)
        return call

    for name in calls:
        monkeypatch.setattr(trainer, name, counted(name, getattr(trainer, name)))
    res = train(paths, tmp_path / "e.safetensors", tiny(tmp_path, ensemble=(0.2, 0.4), **quick))
    assert calls == {"_load_inputs": 1, "_training_pool": 1}
    ens = open_runner(res.model_path, device="cpu")
    assert isinstance(ens, EnsembleRunner) and len(ens.members) == 2
    assert [m.metadata["objective"]["goal_reach"] for m in ens.members] == [0.2, 0.4]
    assert ens.metadata["ensemble_reaches"] == [0.2, 0.4] and ens.goal_level.shape == (2, 3) and ens.sees_object
    assert sorted(p.name for p in tmp_path.glob("e*.safetensors*")) == ["e.safetensors", "e.safetensors.json"]
    # member 0 is the very run a single training with its reach makes (same seed, same data)
    alone = open_runner(train(paths, tmp_path / "a.safetensors", tiny(tmp_path, goal_reach=0.2, **quick)).model_path,
                        device="cpu")
    rng = np.random.default_rng(0)
    pa, pb = (rng.integers(0, 256, (4, 3, 32, 32), dtype=np.uint8) for _ in range(2))
    np.testing.assert_allclose(ens.members[0].rewards_prepped(pa, pb), alone.rewards_prepped(pa, pb), atol=1e-6)
    assert not np.allclose(ens.members[1].rewards_prepped(pa, pb), alone.rewards_prepped(pa, pb), atol=1e-4)
    # and member 1, trained on the pool member 0 built, is the run its reach makes alone, bit for bit
    alone1 = train(paths, tmp_path / "a1.safetensors", tiny(tmp_path, goal_reach=0.4, **quick))
    assert calls == {"_load_inputs": 3, "_training_pool": 3}  # the runs alone: one each
    import torch
    for p_ens, p_alone in zip(ens.members[1].model.parameters(), load_model(alone1.model_path)[0].parameters(), strict=True):
        assert torch.equal(p_ens, p_alone)
    np.testing.assert_allclose(ens.rewards_prepped(pa, pb), np.mean([m.rewards_prepped(pa, pb) for m in ens.members], 0),
                               atol=1e-6)
    with pytest.raises(TrainError, match="not an ensemble"):
        train(paths, tmp_path / "r.safetensors", tiny(tmp_path, ensemble=(0.2, 0.4), resume=tmp_path / "a.safetensors"))
    with pytest.raises(TrainError, match="is an ensemble file"):
        train(paths, tmp_path / "r.safetensors", tiny(tmp_path, resume=res.model_path))
    plain = train(square_demos, tmp_path / "p.safetensors", tiny(tmp_path, input="state", ensemble=(0.2, 0.4)))
    assert not isinstance(open_runner(plain.model_path, device="cpu"), EnsembleRunner)
    assert sorted(p.name for p in tmp_path.glob("p.*")) == ["p.curve.png", "p.safetensors", "p.safetensors.json"]
    assert plain.curve_path.exists() and json.loads(plain.sidecar_path.read_text())["objective"]["goal_reach"] == 0.2


def test_away_gone_ranks_a_view_without_the_object_below_the_demo_frames(tmp_path):
    """--away-gone: a demo frame with its object taken out must score below the frame itself. Trained
    with it, the demos' start frames score above their copies without the object; trained the same
    way without it (the same random stream up to the extra term), they score lower."""
    import numpy as np

    from services.reward.preprocess import FOCUS_FILL, object_masks
    from services.scene.demos import generate_demos
    from tools.train.dataset import iter_frames

    paths = generate_demos("stack_blocks", 3, tmp_path / "demos", seed=0, size=96, max_frames=24, progress=False,
                           codec="lossless")
    margin = {}
    for weight in (0.0, 4.0):
        res = train(paths, tmp_path / f"g{weight}.safetensors",
                    tiny(tmp_path, input="state", epochs=10, holdout=0, away=1.0, away_gone=weight))
        _, meta = load_model(res.model_path)
        assert meta["objective"]["away_gone"] == weight
        runner = TaskFunctionRunner.from_file(res.model_path, device="cpu")
        starts = np.stack([runner.prep(f) for p in paths for f in list(iter_frames(p))[:4]])
        gone = starts.copy()
        gone[np.broadcast_to(object_masks(starts, runner.settings.focus)[:, None], gone.shape)] = FOCUS_FILL
        margin[weight] = runner.rewards_prepped(gone, starts).mean(1)  # R(gone -> frame) > 0: the frame scores higher
    assert (margin[4.0] > 0).mean() >= 0.75, margin
    assert margin[4.0].mean() > margin[0.0].mean() + 0.02, margin


def test_a_frame_that_two_pairs_share_runs_the_network_once():
    """Training scores an anchor in its forward and progress pairs, and an away frame beside its moved and
    its emptied copy: where the augmented frames are equal their h is reused, with the same rewards."""
    import torch

    from services.reward.model import TaskFunction
    from tools.train.trainer import _score

    torch.manual_seed(0)
    model = TaskFunction(3, 3, 32, input="state", dropout=0.3).eval()
    a, b, c = (torch.randint(0, 256, (4, 3, 32, 32), dtype=torch.uint8) for _ in range(3))
    r_ab, (h_a, _) = _score(model, (a, b), "cpu")
    r_ac, h = _score(model, (a, c), "cpu", known=(a, h_a))
    assert h[0] is h_a  # a's h reused
    assert torch.allclose(r_ac, _score(model, (a, c), "cpu")[0], atol=1e-6)
    _, h = _score(model, (c, a), "cpu", known=(a, h_a))
    assert h[1] is h_a  # on either side of the pair
    _, h = _score(model, (b, c), "cpu", known=(a, h_a))
    assert h[0] is not h_a and h[1] is not h_a  # other frames (another augmentation) run the network


def test_occluders_centre_on_each_samples_own_kept_pixels():
    """The kept pixels of a whole batch are found at once: each sample's boxes still centre on its own."""
    import numpy as np
    import torch

    from services.reward.preprocess import FOCUS_FILL
    from tools.train.trainer import _with_erasing

    b = torch.full((3, 3, 64, 64), FOCUS_FILL, dtype=torch.uint8)
    places = [(10, 50), (40, 8), None]  # one kept pixel per sample; the third keeps none
    for i, p in enumerate(places):
        if p:
            b[i, 1, p[0], p[1]] = 250
    a = b.clone()
    oa, ob = _with_erasing(lambda pair, sel=None: pair, 3, 2, np.random.default_rng(0), occlude=True,
                           size_share=0.05)((a, b))
    for i, p in enumerate(places):
        covered = torch.nonzero((ob[i] != b[i]).any(0))  # gray on gray shows only where the box hides p
        if p is None:
            assert torch.equal(oa[i], a[i]) and torch.equal(ob[i], b[i])  # nothing to occlude
            continue
        assert covered.tolist() == [list(p)]  # a box centred on this sample's own kept pixel covers it


def test_regulariser_share_draws_fewer_regulariser_samples(tmp_path, monkeypatch):
    """A share under 1 runs the network on fewer frames per minibatch and says so in the sidecar."""
    import json

    from services.reward import model as model_mod
    from services.scene.demos import generate_demos

    paths = generate_demos("stack_blocks", 3, tmp_path / "demos", seed=0, size=96, max_frames=24, progress=False,
                           codec="lossless")
    frames = {}
    real = model_mod.TaskFunction.hidden_of

    def counting(self, x):
        if self.training:  # the diagnostics after training run the same for both
            frames[share] = frames.get(share, 0) + len(x)
        return real(self, x)

    monkeypatch.setattr(model_mod.TaskFunction, "hidden_of", counting)
    for share in (1.0, 0.5):
        res = train(paths, tmp_path / f"m{share}.safetensors",
                    tiny(tmp_path, input="state", epochs=1, holdout=0, regulariser_share=share))
        meta = json.loads(res.sidecar_path.read_text())
        assert meta["training"]["regulariser_share"] == share and meta["training"]["goal_peak_used"]
    # the anchors' own forward and progress frames stay; the goal peak's, the away and cross-demo frames halve
    assert frames[0.5] < 0.8 * frames[1.0], frames
