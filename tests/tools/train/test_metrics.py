import math

import numpy as np
import pytest
import torch

from services.reward.model import TaskFunction
from services.reward.preprocess import PreprocessSettings
from tools.train.dataset import load_demo
from tools.train.metrics import evaluate, format_metrics, kendall_tau_b


def test_kendall_tau_b_known_values():
    x = np.arange(6)
    assert kendall_tau_b(x, x) == pytest.approx(1.0)
    assert kendall_tau_b(x, -x) == pytest.approx(-1.0)
    # one discordant pair of 10 with no ties: (9 - 1) / 10
    assert kendall_tau_b([1, 2, 3, 4, 5], [1, 2, 3, 5, 4]) == pytest.approx(0.8)
    # ties: tau-b of [1,1,2] vs [1,2,3] = 2 / sqrt(2 * 3)
    assert kendall_tau_b([1, 1, 2], [1, 2, 3]) == pytest.approx(2 / math.sqrt(6))
    assert math.isnan(kendall_tau_b([1, 1, 1], [1, 2, 3]))


def test_evaluate_reports_every_diagnostic(square_demos, tmp_path):
    pre = PreprocessSettings(size=32)
    demos = [load_demo(p, pre, tmp_path) for p in square_demos[:2]]
    torch.manual_seed(0)
    m = evaluate(TaskFunction(3, 3, 32), demos, gap=2)
    assert m["demos"] == 2 and m["truth"] == "sidecar progress"
    for key in ("rank_share", "rank_share_moving", "graded_in_order", "kendall_direct", "kendall_cumulative", "saturation"):
        assert m[key] is not None and -1.0 <= m[key] <= 1.0
    assert set(m["step_rank"]) == {"1", "2", "4", "8"}
    assert len(m["per_demo"]) == 2
    assert "ranking R+>R-" in format_metrics(m)
