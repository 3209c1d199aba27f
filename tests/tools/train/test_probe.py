import torch

from services.reward.model import TaskFunction, TaskFunctionRunner
from services.reward.preprocess import PreprocessSettings


def test_robot_probe_reports_every_direction():
    from tools.train.probe import DIRECTIONS, format_probe, robot_probe

    torch.manual_seed(0)
    meta = {"task": "stack_blocks", "input": PreprocessSettings(size=32).model_dump(mode="json"), "source_size": [64, 64]}
    runner = TaskFunctionRunner(TaskFunction(3, 3, 32), meta, device="cpu")
    p = robot_probe(runner, starts=2, step_m=0.01)
    for name in DIRECTIONS:
        assert p[name]["n"] == 2 and 0.0 <= p[name]["positive_share"] <= 1.0
    assert "toward R>0" in format_probe(p)
