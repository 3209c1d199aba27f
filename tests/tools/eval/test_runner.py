"""The trial harness when a service dies mid-row: the real robot-sim is killed (SIGKILL) before a trial."""

import pytest

from tools.eval.plan import PlanSettings, build_plan


@pytest.mark.slow
def test_a_row_whose_robot_dies_loses_one_trial_and_goes_on_in_fresh_services(tmp_path, monkeypatch):
    from tools.eval import runner
    from tools.eval.artifacts import demo_video, demos_dir, ensure_demos

    plan = build_plan(PlanSettings(tables=("I",), tasks=("stack_blocks",), methods=("engineered",), extra_demos=None,
                                   trials=3, max_steps=3, max_frames=20))
    (row,) = plan.rows.values()
    cache = tmp_path / "cache"
    ensure_demos(cache, row.goal_demos, 1, row.cameras)
    goals = [demo_video(demos_dir(cache, row.goal_demos), 0, c, row.goal_demos.codec) for c in row.cameras]
    trial, killed = runner.RowRig.trial, []

    def crash_before_the_second(self, index, seed, timeout_s=600.0):
        if index == 1 and not killed:
            killed.append(index)
            self.services.kill("robot-sim")  # the real service, as a crash would end it
        return trial(self, index, seed, timeout_s)

    monkeypatch.setattr(runner.RowRig, "trial", crash_before_the_second)
    seen = []
    results = runner.run_row(row, {}, plan.seeds, tmp_path / "logs", None, on_trial=seen.append, goal_images=goals)
    assert [r.trial for r in results] == [0, 1, 2] and seen == results
    assert [r.stop_reason == "service_error" for r in results] == [False, True, False], [r.stop_reason for r in results]
    assert results[0].ok and results[2].ok and results[2].moves > 0  # the trial after the crash ran in fresh services
    assert results[1].message  # what went wrong, for the report's details
    assert (tmp_path / "logs" / "restart1" / "robot-sim.log").is_file()
