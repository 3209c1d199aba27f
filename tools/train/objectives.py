"""Training objectives on scalar rewards R = mean(T(ds)).

paper    -- Algorithm 1 of Jin et al.: maximise ll = D + D^2 / (2 sigma0^2), D = R+ - R-.
            Its average is bounded by 2 (1 + 1/sigma0^2) (14.5 at sigma0^2 = 0.16), reached at
            D = 2. Being convex in D it has a second optimum at D = -2 worth
            -2 + 2/sigma0^2 (10.5 at 0.16, 72% of the bound): ascent drives pairs that start
            wrongly ranked there, so percent of the bound is no quality measure.
ranking  -- logistic ranking -log sigmoid(D / tau), a single optimum at D -> +inf (bounded by
            tanh), plus optional temporal-progress ranking
            R(t -> t+k2) > R(t -> t+k1) > 0 > R(t -> t-k1), which grades rewards by step size
            instead of pushing every forward step to +1.

All functions are pure torch on 1-D tensors of scalar rewards, so tests check the math directly.
"""

from __future__ import annotations

from statistics import NormalDist

import torch
import torch.nn.functional as F


def paper_ll(r_pos: torch.Tensor, r_neg: torch.Tensor, sigma0_sq: float) -> torch.Tensor:
    """Per-sample log-likelihood of Algorithm 1 (to be maximised)."""
    d = r_pos - r_neg
    return d + d * d / (2.0 * sigma0_sq)


def paper_bound(sigma0_sq: float) -> float:
    """Upper bound of the average ll: 2 (1 + 1/sigma0^2)."""
    return 2.0 * (1.0 + 1.0 / sigma0_sq)


def paper_wrong_optimum(sigma0_sq: float) -> float:
    """Value of ll at D = -2, the second (wrong-way) optimum: -2 + 2/sigma0^2."""
    return -2.0 + 2.0 / sigma0_sq


def sigma0_sq_from_confidence(alpha: float) -> float:
    """sigma0^2 from the demonstrator's confidence level alpha in (0, 1).

    The paper derives sigma0 from alpha without giving the formula; we use: alpha is the
    probability that an action drawn from the candidate pool N(R+, sigma0^2) lies within half
    the reward range (|R - R+| < 1). So sigma0 = 1 / z, z = Phi^-1((1 + alpha) / 2).
    alpha = 0.9876 gives sigma0 = 0.4, sigma0^2 = 0.16, the paper's setting (bound 14.5);
    higher confidence -> smaller sigma0 -> higher bound, as the paper describes.
    """
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"confidence alpha {alpha} is out of range: use 0 < alpha < 1")
    z = NormalDist().inv_cdf((1.0 + alpha) / 2.0)
    return 1.0 / (z * z)


def confidence_from_sigma0_sq(sigma0_sq: float) -> float:
    """Inverse of sigma0_sq_from_confidence."""
    z = 1.0 / sigma0_sq**0.5
    return 2.0 * NormalDist().cdf(z) - 1.0


def ranking_loss(d: torch.Tensor, tau: float) -> torch.Tensor:
    """-log sigmoid(D / tau), per sample (softplus form is numerically safe)."""
    return F.softplus(-d / tau)


def progress_loss(r_steps: list[torch.Tensor], r_back: torch.Tensor, tau: float) -> torch.Tensor:
    """Graded temporal-progress ranking, per anchor.

    r_steps[i] = R(t -> t + k_i) for increasing gaps k_0 < k_1 < ...; r_back = R(t -> t - k_0)
    (for an antisymmetric T that is -R(t - k_0 -> t)). Terms: each larger step outranks the
    smaller one, the smallest forward step is above 0, the backward step below 0.
    """
    loss = ranking_loss(r_steps[0], tau) + ranking_loss(-r_back, tau)
    for small, large in zip(r_steps[:-1], r_steps[1:], strict=True):
        loss = loss + ranking_loss(large - small, tau)
    return loss
