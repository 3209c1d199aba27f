"""The UVS state machine against known maps and simulated plants, no bus."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from services.controller.uvs import (
    UVS,
    InvalidObservation,
    ProtocolError,
    UVSSettings,
    broyden_update,
    closed_loop,
    damped_pinv,
)

# ----------------------------------------------------------------------------- simulated plants

L1, L2 = 0.4, 0.35
Q_GOAL = np.array([0.3, 0.5, -0.8])


def fk(q: np.ndarray) -> np.ndarray:
    """A 3-joint arm (base yaw, shoulder, elbow): joint angles -> gripper position in metres."""
    rho = L1 * np.cos(q[1]) + L2 * np.cos(q[1] + q[2])
    return np.array([np.cos(q[0]) * rho, np.sin(q[0]) * rho, L1 * np.sin(q[1]) + L2 * np.sin(q[1] + q[2])])


X_GOAL = fk(Q_GOAL)


def progress_reward(q: np.ndarray) -> np.ndarray:
    """A reward-of-progress vector whose every component is largest at the goal."""
    return -50.0 * (fk(q) - X_GOAL) ** 2


def reward_plant(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    return progress_reward(q_b) - progress_reward(q_a)


def project(x: np.ndarray) -> np.ndarray:
    """Two pinhole cameras (top and side), pixels stacked: depth is observable."""
    top = x - np.array([0.3, 0.1, 1.2])
    side = x - np.array([0.3, -1.2, 0.3])
    return 500.0 * np.array([top[0] / -top[2], top[1] / -top[2], side[0] / side[1], side[2] / side[1]])


def features(q: np.ndarray) -> np.ndarray:
    return project(fk(q))


F_GOAL = features(Q_GOAL)


def starts(n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [Q_GOAL + rng.uniform(-0.3, 0.3, 3) for _ in range(n)]


def assert_bounded(trace, max_step: float) -> None:
    for move in trace.moves:
        assert np.all(np.isfinite(move.dq))
        assert np.linalg.norm(move.dq) <= max_step + 1e-9, move


# ------------------------------------------------------------------------------------ settings


def test_settings_errors_name_value_and_range():
    with pytest.raises(ValidationError, match="broyden_alpha") as err:
        UVSSettings(broyden_alpha=2.0)
    assert "2.0" in str(err.value) and "1" in str(err.value)
    with pytest.raises(ValidationError, match=r"probe=0.04 needs 2\*probe <= max_step=0.05"):
        UVSSettings(probe=0.04)
    with pytest.raises(ValidationError, match="step_rule"):
        UVSSettings(step_rule="newton")
    with pytest.raises(ValidationError, match="extra"):
        UVSSettings(stepsize=1)
    with pytest.raises(ValueError, match="n_joints=0"):
        UVS(UVSSettings(), n_joints=0, d=3)


# ------------------------------------------------------------------------------ J0 and Broyden


@pytest.mark.parametrize("scheme", ["central", "random"])
def test_j0_is_exact_on_a_linear_map_and_returns_to_start(scheme):
    A = np.array([[2.0, -1.0, 0.5], [0.0, 3.0, 1.0]])
    now = [100.0]
    uvs = UVS(UVSSettings(j0_scheme=scheme), n_joints=3, d=2, clock=lambda: now[0])
    kinds = []
    now[0] = 200.0  # time before the first probe does not count
    while uvs.phase == "estimating":
        move = uvs.next_move()
        kinds.append(move.kind)
        now[0] += 0.5  # each move takes half a second of robot time
        uvs.observe(move.dq, A @ move.dq)
    assert uvs.j0_moves == 9
    assert kinds == ["probe", "probe", "return"] * 3
    np.testing.assert_allclose(uvs.J, A, atol=1e-12)
    np.testing.assert_allclose(uvs.offset, 0.0, atol=1e-15)
    assert uvs.j0_time_s == pytest.approx(9 * 0.5)  # first probe to J0, by the injected clock


def test_j0_is_the_central_difference_on_a_nonlinear_map():
    uvs = UVS(UVSSettings(), n_joints=3, d=3)
    q0 = Q_GOAL + np.array([0.2, -0.1, 0.15])
    closed_loop(uvs, q0, reward_plant, max_moves=9)
    p = uvs.settings.probe
    central = np.column_stack(
        [(progress_reward(q0 + p * e) - progress_reward(q0 - p * e)) / (2 * p) for e in np.eye(3)]
    )
    np.testing.assert_allclose(uvs.J, central, atol=1e-12)


def test_broyden_tracks_a_linear_map_along_explored_directions():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 4))
    J = np.zeros((3, 4))
    basis = np.linalg.qr(rng.normal(size=(4, 2)))[0]  # moves only explore a 2-D subspace
    for _ in range(60):
        dq = 0.03 * basis @ rng.normal(size=2)
        J = broyden_update(J, dq, A @ dq, alpha=0.7)
    P = basis @ basis.T
    assert np.linalg.norm((J - A) @ P) < 1e-6 * np.linalg.norm(A)
    # The unexplored direction keeps what J knew there (nothing): no invented information.
    np.testing.assert_allclose(J @ (np.eye(4) - P), 0.0, atol=1e-12)


def test_broyden_tracks_a_smooth_nonlinear_map():
    """Along a path of small moves Broyden keeps J near the local Jacobian; a frozen J0 drifts."""

    def jac(q, h=1e-6):
        return np.column_stack([(fk(q + h * e) - fk(q - h * e)) / (2 * h) for e in np.eye(3)])

    rng = np.random.default_rng(3)
    q = np.array([0.0, 0.2, -0.4])
    J0 = jac(q)
    J = J0.copy()
    errs_broyden, errs_frozen = [], []
    for k in range(200):
        # A slow sweep plus small dithering, as a servo's steps and probes look.
        dq = 0.004 * np.array([1.0, 0.6, -0.8]) + 0.01 * rng.normal(size=3)
        J = broyden_update(J, dq, fk(q + dq) - fk(q), alpha=1.0)
        q = q + dq
        if k >= 150:
            true = jac(q)
            errs_broyden.append(np.linalg.norm(J - true) / np.linalg.norm(true))
            errs_frozen.append(np.linalg.norm(J0 - true) / np.linalg.norm(true))
    assert np.mean(errs_broyden) < 0.1
    assert np.mean(errs_broyden) < 0.3 * np.mean(errs_frozen)


def test_broyden_ignores_a_move_that_did_not_happen():
    J = np.ones((2, 3))
    assert broyden_update(J, np.zeros(3), np.array([5.0, 5.0]), 1.0) is J


# ----------------------------------------------------------------------------------- closed loop


@pytest.mark.parametrize("rule", ["transpose", "pinv"])
def test_reward_loop_ends_near_the_goal(rule):
    finals, starts_m = [], []
    for q0 in starts(6, seed=1):
        uvs = UVS(UVSSettings(step_rule=rule, max_steps=200, patience=30), n_joints=3, d=3)
        trace = closed_loop(uvs, q0, reward_plant)
        assert uvs.phase == "done"
        assert_bounded(trace, uvs.settings.max_step)
        finals.append(np.linalg.norm(fk(trace.q[-1]) - X_GOAL))
        starts_m.append(np.linalg.norm(fk(q0) - X_GOAL))
    assert np.median(starts_m) > 0.1
    assert np.median(finals) < 0.03, finals  # within the probe/trust-region scale of ~2 cm
    assert max(finals) < 0.06, finals


@pytest.mark.parametrize("rule", ["transpose", "pinv"])
def test_error_loop_converges_on_a_linear_plant(rule):
    A = np.array([[400.0, 50.0, -30.0], [20.0, -300.0, 80.0]])
    f_goal = np.array([10.0, -20.0])
    uvs = UVS(UVSSettings(target="error", step_rule=rule, tolerance=0.5), n_joints=3, d=2)
    trace = closed_loop(uvs, np.zeros(3), lambda a, b: A @ (b - a), error=lambda q: f_goal - A @ q)
    assert uvs.stop_reason == "converged"
    assert np.linalg.norm(f_goal - A @ trace.q[-1]) <= 0.5
    assert uvs.step <= 30
    assert_bounded(trace, uvs.settings.max_step)


@pytest.mark.parametrize("rule", ["transpose", "pinv"])
def test_error_loop_with_two_cameras_reaches_the_goal_in_3d(rule):
    for q0 in starts(4, seed=2):
        uvs = UVS(UVSSettings(target="error", step_rule=rule, tolerance=1.0), n_joints=3, d=4)
        trace = closed_loop(
            uvs, q0, lambda a, b: features(b) - features(a), error=lambda q: F_GOAL - features(q)
        )
        assert uvs.stop_reason == "converged"
        assert np.linalg.norm(F_GOAL - features(trace.q[-1])) <= 1.0
        assert np.linalg.norm(fk(trace.q[-1]) - X_GOAL) < 0.01
        assert_bounded(trace, uvs.settings.max_step)


def test_line_search_undoes_a_bad_step_and_halves_the_trust_region():
    A = np.eye(3)
    uvs = UVS(UVSSettings(line_search=True, max_reestimates=0), n_joints=3, d=3)
    while uvs.phase == "estimating":
        m = uvs.next_move()
        uvs.observe(m.dq, A @ m.dq)
    step = uvs.next_move()
    assert step.kind == "step" and np.linalg.norm(step.dq) == pytest.approx(0.05)
    uvs.observe(step.dq, -(A @ step.dq))  # the world reversed: a bad step
    undo = uvs.next_move()
    assert undo.kind == "return"
    np.testing.assert_allclose(undo.dq, -step.dq)
    uvs.observe(undo.dq, A @ step.dq)
    retry = uvs.next_move()
    assert retry.kind == "step" and np.linalg.norm(retry.dq) <= 0.025 + 1e-12
    uvs.observe(retry.dq, np.full(3, 0.5))
    assert uvs.status()["scale"] == 1.0  # a good step restores the trust region


def saturating_plant(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Like a learned task function: +-1 for any move of probe size, the sign right."""
    return np.tanh(40.0 * (progress_reward(q_b) - progress_reward(q_a)))


def test_refine_reaches_the_optimum_of_a_saturating_reward_where_a_fixed_trust_region_stalls():
    fixed, refined = [], []
    for q0 in starts(6, seed=3):
        for out, refine in ((fixed, False), (refined, True)):
            uvs = UVS(UVSSettings(refine=refine, max_steps=60, patience=60, min_scale=0.05), n_joints=3, d=3)
            trace = closed_loop(uvs, q0, saturating_plant)
            assert uvs.phase == "done"
            assert_bounded(trace, uvs.settings.max_step)
            out.append(np.linalg.norm(fk(trace.q[-1]) - X_GOAL))
    assert np.median(refined) < 0.01, refined
    assert np.median(refined) < 0.7 * np.median(fixed), (refined, fixed)  # measured 0.63 vs 1.4 cm


def test_refine_halves_probes_after_a_bad_step_and_stops_converged_under_min_scale():
    A = np.eye(3)
    uvs = UVS(UVSSettings(refine=True, min_scale=0.5, return_to_best=False), n_joints=3, d=3)
    while uvs.phase == "estimating":
        m = uvs.next_move()
        uvs.observe(m.dq, A @ m.dq)
    step = uvs.next_move()
    uvs.observe(step.dq, -(A @ step.dq))  # a bad step
    assert uvs.phase == "estimating" and uvs.status()["scale"] == 0.5
    probe = uvs.next_move()
    assert probe.kind == "probe" and np.linalg.norm(probe.dq) == pytest.approx(0.5 * uvs.settings.probe)
    uvs.observe(probe.dq, A @ probe.dq)
    while uvs.phase == "estimating":
        m = uvs.next_move()
        uvs.observe(m.dq, A @ m.dq)
    step = uvs.next_move()
    assert np.linalg.norm(step.dq) <= 0.5 * uvs.settings.max_step + 1e-12
    uvs.observe(step.dq, -(A @ step.dq))  # bad again: the scale would fall under min_scale
    assert uvs.next_move() is None and uvs.stop_reason == "converged"


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    rule=st.sampled_from(["transpose", "pinv"]),
    line_search=st.booleans(),
    max_step=st.floats(0.01, 0.3),
    gain=st.floats(0.1, 5.0),
    rank=st.integers(0, 3),
)
def test_every_move_stays_in_the_trust_region(seed, rule, line_search, max_step, gain, rank):
    rng = np.random.default_rng(seed)
    A = rng.normal(scale=rng.uniform(1e-3, 1e3), size=(3, rank)) @ rng.normal(size=(rank, 3))
    s = UVSSettings(
        step_rule=rule,
        line_search=line_search,
        max_step=max_step,
        probe=max_step / 2,
        gain=gain,
        max_steps=40,
        patience=10,
    )
    noise = np.random.default_rng(seed + 1)
    trace = closed_loop(UVS(s, 3, 3), np.zeros(3), lambda a, b: A @ (b - a) + 0.05 * noise.normal(size=3))
    assert_bounded(trace, max_step)


# ------------------------------------------------------------------------------------- singular


def test_damped_pinv_of_zero_and_near_singular_jacobians_is_finite_and_bounded():
    assert np.all(damped_pinv(np.zeros((3, 3)), 0.01) == 0)
    J = np.array([[1.0, 0, 0], [0, 1e-14, 0], [0, 0, 0]])
    P = damped_pinv(J, 0.0)
    assert np.all(np.isfinite(P)) and np.abs(P).max() <= 1.0 + 1e-9
    P = damped_pinv(np.diag([1.0, 1e-4, 0.0]), 0.01)
    assert np.abs(P).max() < 60  # undamped it would be 1e4


def test_zero_jacobian_error_target_reestimates_then_stops_singular():
    s = UVSSettings(target="error", max_reestimates=2)
    uvs = UVS(s, n_joints=3, d=2)
    trace = closed_loop(uvs, np.zeros(3), lambda a, b: np.zeros(2), error=lambda q: np.array([50.0, 0.0]))
    assert uvs.stop_reason == "singular_jacobian"
    assert uvs.reestimates == 2 and uvs.j0_moves == 27
    assert uvs.step == 0
    assert_bounded(trace, s.max_step)


def test_rank_one_jacobian_gives_bounded_finite_steps_for_both_rules():
    A = np.outer([1.0, 0.9, 1.1], [2.0, -1.0, 0.5])  # the learned task function's near rank-1 case
    for rule in ["transpose", "pinv"]:
        uvs = UVS(UVSSettings(step_rule=rule, max_steps=20), 3, 3)
        trace = closed_loop(uvs, np.zeros(3), lambda a, b: A @ (b - a))
        assert_bounded(trace, 0.05)
        assert uvs.accumulated_reward > 0.5


def test_a_joint_that_cannot_move_gets_a_zero_column_not_nan():
    A = np.array([[1.0, 2.0, 3.0]])
    uvs = UVS(UVSSettings(max_steps=5), 3, 1)
    closed_loop(uvs, np.zeros(3), lambda a, b: A @ (b - a), clamp=lambda q: q * np.array([1.0, 1.0, 0.0]))
    assert np.all(np.isfinite(uvs.J))
    assert uvs.J[0, 2] == 0.0


# ------------------------------------------------------------------------------ bad input, order


def test_nan_and_misshapen_observations_are_rejected_and_the_move_stays_pending():
    uvs = UVS(UVSSettings(), 3, 2)
    move = uvs.next_move()
    with pytest.raises(InvalidObservation, match="finite") as err:
        uvs.observe(move.dq, [np.nan, 0.0])
    assert isinstance(err.value, ValueError)
    with pytest.raises(InvalidObservation, match=r"shape \(2,\)"):
        uvs.observe(move.dq, [0.0, 0.0, 0.0])
    with pytest.raises(InvalidObservation, match="applied dq"):
        uvs.observe([np.inf, 0, 0], [0.0, 0.0])
    uvs.observe(move.dq, [0.1, 0.2])  # still pending, accepted now
    assert uvs.j0_moves == 1
    e_uvs = UVS(UVSSettings(target="error"), 3, 2)
    with pytest.raises(InvalidObservation):
        e_uvs.set_desired([np.nan, 1.0])


def test_calls_out_of_order_raise_protocol_errors():
    uvs = UVS(UVSSettings(), 3, 2)
    with pytest.raises(ProtocolError, match="without a pending move"):
        uvs.observe(np.zeros(3), np.zeros(2))
    uvs.next_move()
    with pytest.raises(ProtocolError, match="before observe"):
        uvs.next_move()
    with pytest.raises(ProtocolError, match="target='error'"):
        uvs.set_desired([1.0, 2.0])
    e_uvs = UVS(UVSSettings(target="error"), 3, 2)
    for _ in range(9):
        m = e_uvs.next_move()
        e_uvs.observe(m.dq, np.ones(2))
    with pytest.raises(ProtocolError, match="set_desired"):
        e_uvs.next_move()


# ------------------------------------------------------------------------------------ stopping


def test_converged_when_started_at_the_reward_optimum():
    uvs = UVS(UVSSettings(), 3, 3)
    trace = closed_loop(uvs, Q_GOAL.copy(), reward_plant)
    assert uvs.stop_reason == "converged" and uvs.step == 0 and len(trace.moves) == 9
    np.testing.assert_allclose(trace.q[-1], Q_GOAL)


def test_converged_when_the_error_is_within_tolerance():
    A = np.eye(2, 3) * 100
    uvs = UVS(UVSSettings(target="error", tolerance=3.0), 3, 2)
    closed_loop(uvs, np.zeros(3), lambda a, b: A @ (b - a), error=lambda q: np.array([2.0, 1.0]) - A @ q)
    assert uvs.stop_reason == "converged" and uvs.step == 0


def test_max_steps_on_an_endless_slope():
    uvs = UVS(UVSSettings(max_steps=7), 3, 2)
    trace = closed_loop(uvs, np.zeros(3), lambda a, b: np.array([1.0, 2.0]) * np.sum(b - a))
    assert uvs.stop_reason == "max_steps" and uvs.step == 7
    assert trace.moves[-1].kind == "step"  # the last position was the best: nothing to return to


def _rise_plateau_fall(q):
    return min(q[0], 0.06) - 2.0 * max(q[0] - 0.09, 0.0)


def test_no_progress_when_the_score_stops_improving():
    uvs = UVS(UVSSettings(patience=4, r_thres=-1.0, max_reestimates=0), 3, 1)
    trace = closed_loop(
        uvs, np.zeros(3), lambda a, b: np.array([_rise_plateau_fall(b) - _rise_plateau_fall(a)])
    )
    assert uvs.stop_reason == "no_progress"
    assert _rise_plateau_fall(trace.q[-1]) == pytest.approx(0.05)  # the best point visited


@pytest.mark.parametrize("back", [True, False])
def test_return_to_best_on_stop(back):
    uvs = UVS(UVSSettings(max_steps=3, r_thres=-1.0, return_to_best=back), 3, 1)
    trace = closed_loop(
        uvs, np.zeros(3), lambda a, b: np.array([_rise_plateau_fall(b) - _rise_plateau_fall(a)])
    )
    assert uvs.stop_reason == "max_steps"
    kinds = [m.kind for m in trace.moves[9:]]
    if back:  # steps to 0.05 (best), 0.10, 0.15; then back 0.10 in two moves within the trust region
        assert kinds == ["step"] * 3 + ["return"] * 2
        np.testing.assert_allclose(trace.q[-1], [0.05, 0, 0], atol=1e-12)
        assert_bounded(trace, 0.05)
    else:
        assert kinds == ["step"] * 3
        np.testing.assert_allclose(trace.q[-1], [0.15, 0, 0], atol=1e-12)


def test_reestimates_on_bad_steps_are_capped():
    A = np.diag([1.0, 2.0, 3.0])
    uvs = UVS(UVSSettings(max_reestimates=2, patience=5), 3, 3)
    kinds = []
    while (move := uvs.next_move()) is not None:
        kinds.append(move.kind)
        sign = -0.5 if move.kind == "step" else 1.0  # probes see the truth, steps always go wrong
        uvs.observe(move.dq, sign * A @ move.dq)
    assert uvs.reestimates == 2 and uvs.j0_moves == 27
    assert uvs.stop_reason == "no_progress"


def test_stop_and_status():
    uvs = UVS(UVSSettings(), 3, 2)
    m = uvs.next_move()
    uvs.observe(m.dq, [0.1, -0.1])
    status = uvs.status()
    json.dumps(status)
    assert status["phase"] == "estimating" and status["j0_moves"] == 1 and len(status["J"]) == 2
    uvs.stop()
    assert uvs.phase == "done" and uvs.stop_reason == "stopped" and uvs.next_move() is None


@pytest.mark.parametrize("refine", [True, False])
def test_a_blind_step_is_undone_and_the_servo_never_walks_on_without_a_signal(refine):
    """Past a radius the task function sees nothing (the object left the view): reward exactly 0."""
    A = np.eye(3)

    def plant(q_a, q_b):
        return np.zeros(3) if np.linalg.norm(q_b) > 0.06 else A @ (q_b - q_a)

    uvs = UVS(UVSSettings(refine=refine, max_steps=30, patience=30, return_to_best=False), n_joints=3, d=3)
    trace = closed_loop(uvs, np.zeros(3), plant)  # rewards keep saying "more of the same": out it goes
    kinds = [m.kind for m in trace.moves]
    first_blind = next(i for i, q in enumerate(trace.q[1:]) if np.linalg.norm(q) > 0.06)
    assert trace.moves[first_blind].kind == "step" and kinds[first_blind + 1] == "return"
    np.testing.assert_allclose(trace.moves[first_blind + 1].dq, -trace.moves[first_blind].dq)
    assert max(np.linalg.norm(q) for q in trace.q) < 0.06 + uvs.settings.max_step + 1e-9
    assert np.linalg.norm(trace.q[-1]) <= 0.06  # it ends where the object is seen
    assert_bounded(trace, uvs.settings.max_step)
