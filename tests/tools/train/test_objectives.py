import math

import pytest
import torch

from tools.train import objectives as obj


@pytest.mark.parametrize("sigma0_sq", [0.16, 0.5, 1.0])
def test_paper_objective_bound_is_reached_at_d_2(sigma0_sq):
    r_pos, r_neg = torch.ones(8), -torch.ones(8)
    assert obj.paper_ll(r_pos, r_neg, sigma0_sq).mean().item() == pytest.approx(2 * (1 + 1 / sigma0_sq))
    assert obj.paper_bound(sigma0_sq) == pytest.approx(2 * (1 + 1 / sigma0_sq))


def test_paper_bound_is_14_5_at_0_16():
    assert obj.paper_bound(0.16) == pytest.approx(14.5)


def test_paper_objective_second_optimum_at_d_minus_2():
    s = 0.16
    wrong = obj.paper_ll(-torch.ones(1), torch.ones(1), s).item()
    assert wrong == pytest.approx(obj.paper_wrong_optimum(s)) and wrong == pytest.approx(10.5)
    assert wrong / obj.paper_bound(s) == pytest.approx(0.724, abs=1e-3)
    # a local maximum on [-2, 2]: moving D up from -2 lowers the value
    d = torch.tensor([-2.0, -1.9])
    vals = d + d * d / (2 * s)
    assert vals[0] > vals[1]


def test_paper_gradient_pushes_wrong_pairs_further_wrong():
    s = 0.16
    d = torch.tensor(-1.0, requires_grad=True)
    (d + d * d / (2 * s)).backward()
    assert d.grad < 0  # ascent lowers D below -1: the wrong-way optimum attracts


def test_confidence_mapping_round_trip_and_paper_value():
    assert obj.sigma0_sq_from_confidence(0.9876) == pytest.approx(0.16, rel=0.01)
    assert obj.confidence_from_sigma0_sq(0.16) == pytest.approx(0.98758, abs=1e-4)
    assert obj.sigma0_sq_from_confidence(0.99) < obj.sigma0_sq_from_confidence(0.9)
    with pytest.raises(ValueError, match="0 < alpha < 1"):
        obj.sigma0_sq_from_confidence(1.0)


def test_ranking_loss_values():
    d = torch.tensor([-2.0, 0.0, 2.0])
    loss = obj.ranking_loss(d, 0.5)
    assert loss[1].item() == pytest.approx(math.log(2))
    assert loss[0] > loss[1] > loss[2]
    assert obj.ranking_loss(torch.tensor([1e4]), 0.1).item() == pytest.approx(0.0)


def test_progress_loss_prefers_graded_order():
    good = obj.progress_loss([torch.tensor([0.3]), torch.tensor([0.8])], torch.tensor([-0.3]), 0.1)
    swapped = obj.progress_loss([torch.tensor([0.8]), torch.tensor([0.3])], torch.tensor([-0.3]), 0.1)
    wrong_sign = obj.progress_loss([torch.tensor([-0.3]), torch.tensor([0.8])], torch.tensor([0.3]), 0.1)
    assert good < swapped and good < wrong_sign
