"""The reward service's logic without the bus: the goal gap travels with every pair reply."""

import numpy as np
import torch

from schemas import RewardPairQuery
from services.reward.engine import RewardEngine
from services.reward.model import TaskFunction, TaskFunctionRunner
from services.reward.preprocess import PreprocessSettings


def runner(seed: int, goal_level: bool) -> TaskFunctionRunner:
    torch.manual_seed(seed)
    meta = {"task": "stack_blocks", "input": PreprocessSettings(size=32).model_dump(mode="json")}
    if goal_level:
        meta["goal_level"] = [0.5, -0.2, 0.1]
    return TaskFunctionRunner(TaskFunction(3, 3, 32, input="state"), meta, device="cpu")


def test_pair_replies_carry_the_goal_gap_stacked_like_the_rewards():
    rng = np.random.default_rng(0)
    imgs = {c: [rng.integers(0, 256, (40, 50, 3), dtype=np.uint8) for _ in range(2)] for c in ("main", "left")}
    engine = RewardEngine({"main": runner(1, True), "left": runner(2, True)})
    for cam, frames in imgs.items():
        for seq, img in enumerate(frames, start=1):
            engine.add_frame(cam, seq, img)
    reply = engine.answer(RewardPairQuery(cameras=["main", "left"], seq_a=[1, 1], seq_b=[2, 2]))
    assert reply.ok, reply.error
    expected = np.concatenate([engine.runners[c].to_goal_prepped(engine.runners[c].prep(imgs[c][1])[None])[0]
                               for c in ("main", "left")])
    np.testing.assert_allclose(reply.to_goal, expected, atol=1e-5)
    assert len(reply.to_goal) == len(reply.r) == 6
    # the same gap before its tanh: it keeps growing where to_goal rounds to 1
    np.testing.assert_allclose(np.tanh(reply.level_gap), reply.to_goal, atol=1e-5)
    assert len(reply.level_gap) == 6

    mixed = RewardEngine({"main": runner(1, True), "left": runner(2, False)})  # one model without a level
    for cam, frames in imgs.items():
        for seq, img in enumerate(frames, start=1):
            mixed.add_frame(cam, seq, img)
    reply = mixed.answer(RewardPairQuery(cameras=["main", "left"], seq_a=[1, 1], seq_b=[2, 2]))
    assert reply.ok and len(reply.r) == 6 and reply.to_goal == [] == reply.level_gap  # no gap rather than half a gap


def test_a_carrier_hidden_model_refuses_frames_that_show_the_carrier_and_keeps_what_it_had():
    import pytest

    torch.manual_seed(0)
    meta = {"task": "plug_in", "input": PreprocessSettings(size=32, carrier_hidden=True).model_dump(mode="json")}
    engine = RewardEngine({"main": TaskFunctionRunner(TaskFunction(3, 3, 32, input="state"), meta, device="cpu")})
    img = np.random.default_rng(0).integers(0, 256, (40, 50, 3), dtype=np.uint8)
    engine.add_frame("main", 1, img, carrier_hidden=True)
    with pytest.raises(ValueError, match="start the camera with --hide-carrier"):
        engine.add_frame("main", 2, img)  # a camera that shows the robot
    engine.add_frame("main", 3, img, carrier_hidden=True)
    assert engine.answer(RewardPairQuery(cameras=["main"], seq_a=[1], seq_b=[3])).ok
    with pytest.raises(ValueError, match="without --hide-carrier"):
        RewardEngine({"main": runner(1, False)}).add_frame("main", 1, img, carrier_hidden=True)


def test_a_scene_hidden_model_refuses_frames_that_show_the_scene():
    import pytest

    torch.manual_seed(0)
    pre = PreprocessSettings(size=32, carrier_hidden=True, scene_hidden=True)
    engine = RewardEngine({"main": TaskFunctionRunner(TaskFunction(3, 3, 32, input="state"),
                                                      {"task": "plug_in", "input": pre.model_dump(mode="json")},
                                                      device="cpu")})
    img = np.random.default_rng(0).integers(0, 256, (40, 50, 3), dtype=np.uint8)
    engine.add_frame("main", 1, img, carrier_hidden=True, scene_hidden=True)
    with pytest.raises(ValueError, match="whose scene is hidden.*with --hide-scene"):
        engine.add_frame("main", 2, img, carrier_hidden=True)  # a camera that hides only the robot
    with pytest.raises(ValueError, match="carrier_hidden as well"):
        PreprocessSettings(scene_hidden=True)


def test_a_refusal_for_frames_not_held_names_them_and_what_is_held_per_camera():
    rng = np.random.default_rng(0)
    engine = RewardEngine({"main": runner(1, False), "left": runner(2, False)}, capacity=4)
    for seq in (3, 4, 6, 7, 8):  # frame 5 dropped on the way, 1..3 pushed out (and 3 by 8)
        engine.add_frame("main", seq, rng.integers(0, 256, (40, 50, 3), dtype=np.uint8))

    def refusal(cameras, a, b):
        q = RewardPairQuery(cameras=cameras, seq_a=a, seq_b=b)
        quick, answered = engine.triage(q), engine.answer(q)
        assert quick.missing == answered.missing and quick.held == answered.held
        assert not answered.ok and answered.error
        return answered.missing, {c: (h.lo, h.hi) for c, h in answered.held.items()}

    assert refusal(["main"], [4], [5]) == ({"main": [5]}, {"main": (4, 8)})  # dropped: inside the range
    assert refusal(["main"], [1], [500]) == ({"main": [1, 500]}, {"main": (4, 8)})  # expired and far ahead
    assert refusal(["main", "left"], [4, 1], [6, 2]) == ({"left": [1, 2]}, {})  # left: nothing received yet
    assert refusal(["main", "main"], [9, 4], [5, 9]) == ({"main": [9, 5]}, {"main": (4, 8)})  # each named once
    nocam = engine.answer(RewardPairQuery(cameras=["top"], seq_a=[1], seq_b=[2]))
    assert not nocam.ok and "not served" in nocam.error and nocam.missing == {} and nocam.held == {}


def test_pair_replies_say_how_much_of_the_object_frame_b_shows_where_the_model_knows_it():
    red, blue = (0.86, 0.1, 0.1), (0.1, 0.2, 0.86)
    torch.manual_seed(0)
    meta = {"task": "stack_blocks", "input": PreprocessSettings(size=32, focus=(red, blue)).model_dump(mode="json"),
            "goal_object": {"rule": "focus", "goal_px": 16.0}}
    knows = TaskFunctionRunner(TaskFunction(3, 3, 32, input="state"), meta, device="cpu")
    gray = np.full((64, 64, 3), 128, np.uint8)
    seen, gone = gray.copy(), gray.copy()
    seen[20:28, 20:28] = (219, 26, 26)  # an 8x8 red block at 64 px: 4x4 = 16 pixels at 32 px
    seen[40:48, 20:28] = gone[40:48, 20:28] = (26, 51, 219)  # the blue target in both
    engine = RewardEngine({"main": knows, "left": runner(2, True)})  # left's model does not know its object
    for cam in ("main", "left"):
        engine.add_frame(cam, 1, seen)
        engine.add_frame(cam, 2, gone)
    both = engine.answer(RewardPairQuery(cameras=["main", "left"], seq_a=[2, 2], seq_b=[1, 1]))
    assert both.ok and set(both.object_share) == {"main"} and 0.8 <= both.object_share["main"] <= 1.2
    out = engine.answer(RewardPairQuery(cameras=["main", "left"], seq_a=[1, 1], seq_b=[2, 2]))
    assert out.ok and out.object_share == {"main": 0.0}  # the block left main's input
