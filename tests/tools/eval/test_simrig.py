"""The in-process rig (tools/eval/simrig.py) and the bus rig (the services, through the trial harness)
run the same step protocol: a short seeded engineered trial ends the same way on both."""

import argparse

import pytest

from services.controller.__main__ import add_uvs_arguments, uvs_settings_from_args
from tools.eval.plan import RowSpec
from tools.eval.runner import RowRig

SEED, MAX_STEPS = 7, 3


def in_process_trial() -> dict:
    from services.controller.config import task_colours
    from services.controller.engineered import EngineeredTaskFunction, point_to_point_for
    from services.controller.servo import run_servo
    from tools.eval.simrig import SimRig

    p = argparse.ArgumentParser()
    add_uvs_arguments(p)
    args = p.parse_args(["--max-steps", str(MAX_STEPS)])  # the controller service's defaults otherwise
    args.task_function = "engineered"
    rig = SimRig(task="stack_blocks", seed=SEED)
    try:
        rig.world.reset(SEED)
        tf = EngineeredTaskFunction(point_to_point_for(*task_colours("stack_blocks")), None)
        return run_servo(rig, tf, uvs_settings_from_args(args)).summary().model_dump()
    finally:
        rig.close()


@pytest.mark.slow
def test_in_process_and_bus_rigs_agree_on_a_seeded_trial(tmp_path):
    row = RowSpec(task="stack_blocks", method="engineered", controller="engineered", max_steps=MAX_STEPS)
    with RowRig(row, {}, tmp_path / "logs", seed=SEED) as rig:
        bus, _start, _end = rig.trial(0, SEED)
    mine = in_process_trial()
    assert bus.ok and mine["steps"] == bus.steps <= MAX_STEPS and mine["j0_moves"] == bus.j0_moves > 0
    assert (mine["stop_reason"], mine["moves"]) == (bus.stop_reason, bus.moves)
    assert mine["start_pixel_error"] == pytest.approx(bus.start_pixel_error, abs=0.5)
    assert mine["start_pixel_error"] - mine["pixel_error"] > 5  # a trial that moved, so agreeing says something
    assert mine["pixel_error"] == pytest.approx(bus.pixel_error, abs=1.0)
    assert mine["error_3d_m"] == pytest.approx(bus.error_3d_m, abs=0.002)
