import argparse

import pytest

from schemas.tasks import TASKS
from services.controller.__main__ import add_uvs_arguments, parser, settings_from_args, uvs_settings_from_args
from services.controller.config import ControllerSettings


def parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    p.add_argument("--task-function", default="learned")
    add_uvs_arguments(p)
    return p.parse_args(list(argv))


@pytest.mark.parametrize("argv,refine", [
    ((), True),                                      # learned rewards saturate: refine by default
    (("--task-function", "engineered"), False),      # an error target has its own tolerance rule
    (("--refine", "off"), False),
    (("--task-function", "engineered", "--refine", "on"), True),
])
def test_refine_follows_the_task_function_unless_given(argv, refine):
    assert uvs_settings_from_args(parse(*argv)).refine is refine


def test_bad_min_scale_names_the_field():
    with pytest.raises(ValueError, match="min_scale"):
        uvs_settings_from_args(parse("--min-scale", "0"))


def test_goal_tolerance_reaches_the_settings_and_is_bounded():
    assert uvs_settings_from_args(parse("--goal-tolerance", "0.35")).goal_tolerance == 0.35
    with pytest.raises(ValueError, match="goal_tolerance"):
        uvs_settings_from_args(parse("--goal-tolerance", "1.5"))


def test_engineered_colours_come_from_the_task_or_the_command_line():
    plug = settings_from_args(parser().parse_args(["--task-function", "engineered", "--task", "plug_in"]))
    assert plug.object_rgb == tuple(round(255 * c) for c in TASKS["plug_in"].object_rgb)
    assert plug.target_rgb == tuple(round(255 * c) for c in TASKS["plug_in"].target_rgb)
    assert settings_from_args(parser().parse_args([])).object_rgb != plug.object_rgb  # stack_blocks' red block
    own = settings_from_args(parser().parse_args(["--task-function", "engineered", "--object-rgb", "10,200,30",
                                                  "--target-rgb", "0,0,255"]))
    assert (own.object_rgb, own.target_rgb) == ((10, 200, 30), (0, 0, 255))


@pytest.mark.parametrize("bad", ["1,2", "1,2,300", "a,b,c"])
def test_a_bad_colour_is_refused_by_the_parser(bad, capsys):
    with pytest.raises(SystemExit):
        parser().parse_args(["--object-rgb", bad])
    assert "R,G,B" in capsys.readouterr().err


def test_engineered_settings_without_colours_are_refused():
    with pytest.raises(ValueError, match="object_rgb and target_rgb"):
        ControllerSettings(task_function="engineered")
    assert ControllerSettings().object_rgb is None  # the learned task function needs none


def test_goal_gap_can_be_switched_off():
    assert uvs_settings_from_args(parse()).use_goal_gap is True
    assert uvs_settings_from_args(parse("--goal-gap", "off")).use_goal_gap is False


def test_reprobe_after_defaults_to_the_servos_own_default():
    from services.controller.uvs import UVSSettings

    assert uvs_settings_from_args(parse()).reprobe_after == UVSSettings().reprobe_after


def test_fold_undo_is_on_and_fold_j0_off_by_default_and_both_can_be_switched():
    assert uvs_settings_from_args(parse()).fold_undo is True
    assert uvs_settings_from_args(parse("--fold-undo", "off")).fold_undo is False
    assert uvs_settings_from_args(parse()).fold_j0 is False
    assert uvs_settings_from_args(parse("--fold-j0", "on")).fold_j0 is True
