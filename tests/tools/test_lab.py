import argparse

from tools.lab import by_start, start_distances_cm, summarise, table


def _draw(name, cm2, field_cm):
    trials = [{"cm": 1.0 if i < cm2 else 9.0, "px": 5.0 if i < cm2 else 60.0, "moves": 40,
               "j0_moves": 12, "j0_time_s": 6.0 + i,
               "stop": "converged" if i in (0, 9) else "no_progress"} for i in range(10)]  # the last: a false one
    return {"draw": f"/x/{name}", "field": {"max_offset_cm": field_cm, "above_goal_share": 0.01, "toward_share": 0.9},
            "trials": trials, "counts": {"px20": cm2, "cm1": cm2, "cm2": cm2, "n": 10}}


def test_summary_and_table_give_mean_and_worst_draw():
    draws = [_draw("a", 9, 0.0), _draw("b", 6, 3.0)]
    s = summarise(draws)
    assert s["cm2"] == {"mean": 7.5, "worst": 6} and s["field_max_cm"]["worst"] == 3.0
    md = table([{"tag": "r", "draws": draws, "summary": s}])
    assert "| r | a | 9/10 | 9/10 | 9/10 | 1.0 cm | 40 | 12 | 10.5 | 2 (1) | 0.0 cm | 1.0% | 0.90 |" in md
    assert "| r | mean (worst) | 7.5 (6) |" in md


def test_by_start_pools_runs_per_draw_and_start_and_says_where_failures_went():
    def run(ends):  # one draw "a", starts 0 and 1 from 12 cm; failures past 2 cm
        return {"draws": [{"draw": "/x/a", "trials": [
            {"seed": s, "cm": cm, "px": 5.0 if cm < 2 else 90.0, "stop": "converged" if cm < 2 else "local_optimum",
             "start_cm": 12.0} for s, cm in enumerate(ends)]}]}
    md = by_start([run([1.0, 20.0]), run([1.5, 8.0])])
    assert "| a | 0 | 12.0 cm | 2/2 | - | - | - |" in md
    assert "| a | 1 | 12.0 cm | 0/2 | local_optimum 2 | 14.0 cm | 1/2 |" in md
    assert md.endswith("Failures that ended further from the goal than they started: 1 of 2.")


def test_start_distances_come_from_the_seeded_scene():
    far = start_distances_cm("arm6", "stack_blocks", [0, 4])
    assert 5 < far[0] < far[4] < 25  # seeded starts lie 9-17 cm out; seed 4 is the farther


def test_servo_args_reach_the_servo_on_top_of_the_controllers_defaults():
    import pytest

    from services.controller.__main__ import add_uvs_arguments, uvs_settings_from_args
    from tools.lab import servo_settings

    p = argparse.ArgumentParser()
    p.add_argument("--task-function", default="learned")
    add_uvs_arguments(p)
    defaults = uvs_settings_from_args(p.parse_args([]))
    s = servo_settings(40, ["--goal-tolerance", "0.35", "--reprobe-after", "3"])
    assert (s.max_steps, s.goal_tolerance, s.reprobe_after) == (40, 0.35, 3)
    assert s.refine == defaults.refine and s.probe == defaults.probe
    with pytest.raises(ValueError, match="no-such-flag"):
        servo_settings(40, ["--no-such-flag"])


def test_bad_train_or_servo_options_are_named_before_any_training():
    from tools.lab import check_options

    assert check_options(["--time-budget", "0"], ["--goal-tolerance", "0.3"], 60) is None
    assert "goal_reach" in check_options(["--goal-reach", "1.5"], [], 60)
    assert check_options([], ["--goal-tolerance", "2"], 60).startswith("--servo-args")
    assert check_options(["--no-such"], [], 60).startswith("--train-args")


def test_an_ensemble_of_tags_without_their_models_is_refused_before_any_work(tmp_path, capsys):
    from tools.lab import add_arguments, run

    p = argparse.ArgumentParser()
    add_arguments(p)
    draw = tmp_path / "d1"
    draw.mkdir()
    assert run(p.parse_args([str(draw), "--ensemble", "x,y", "--out", str(tmp_path / "lab")])) == 2
    assert "--ensemble needs the models" in capsys.readouterr().err


def test_the_lab_trains_on_every_demo_of_a_draw_as_eval_does(tmp_path):
    """Lab figures stand for the services' rows only if the models see the same demos: eval trains
    with none held out, and so must the lab (its own options still come last and win)."""
    from tools.lab import train_argv
    from tools.train.cli import add_arguments, settings_from_args

    videos = [tmp_path / f"demo_{i:03d}.mp4" for i in range(11)]
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    s = settings_from_args(parser.parse_args(train_argv(videos, tmp_path / "m.safetensors", ["--head", "keypoints"])))
    assert s.holdout == 0 and s.head == "keypoints" and not s.probe and not s.field
    s = settings_from_args(parser.parse_args(train_argv(videos, tmp_path / "m.safetensors", ["--holdout", "3"])))
    assert s.holdout == 3


def test_end_frames_show_every_camera_as_seen_and_as_its_model_saw_it(tmp_path, model_file):
    """A row per camera: start, end, and the end as the model's input (here a 32 px model, enlarged)."""
    import cv2
    import numpy as np

    from services.reward.model import open_runner
    from tools.lab import save_end_frames

    run = open_runner(model_file, device="cpu")
    rng = np.random.default_rng(0)
    start, end = ([rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for _ in range(2)] for _ in range(2))
    save_end_frames(tmp_path / "seed0.png", {"main": run, "left": run}, start, end)
    img = cv2.imread(str(tmp_path / "seed0.png"))
    assert img.shape == (128, 192, 3)
    np.testing.assert_array_equal(img[64 + 40:, 64 + 8:128, ::-1], end[1][40:, 8:])  # left's end, under its label
