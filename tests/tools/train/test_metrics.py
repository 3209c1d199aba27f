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


def test_a_state_model_is_scored_from_each_frames_potential_as_by_its_pairs():
    """The diagnostics of a state-input model score each frame once; every pair's reward is what
    scoring the pair itself gives (dropout off), so the figures do not depend on which way was used."""
    from tools.train.metrics import _pair_scorer, reward_vectors

    torch.manual_seed(0)
    model = TaskFunction(3, 3, 32, input="state", dropout=0.3).eval()
    frames = torch.randint(0, 256, (12, 3, 32, 32), dtype=torch.uint8)
    ia, ib = np.array([0, 3, 5, 11, 2]), np.array([1, 3, 0, 4, 11])
    by_potential = _pair_scorer(model, frames)(ia, ib)
    assert np.allclose(by_potential, reward_vectors(model, frames, ia, ib), atol=1e-5)
    assert np.all(by_potential[1] == 0)  # a frame to itself
