import argparse

import pytest

from services.controller.__main__ import add_uvs_arguments, uvs_settings_from_args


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
