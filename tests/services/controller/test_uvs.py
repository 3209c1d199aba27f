"""The UVS state machine against known maps and simulated plants, no bus.

(Long: one test module per module under test, and the UVS has many stop rules, each with tests.)"""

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


@pytest.mark.parametrize(("scheme", "moves"), [("one_sided", 4), ("central", 9), ("random", 9)])
def test_j0_is_exact_on_a_linear_map_and_returns_to_start(scheme, moves):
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
    assert uvs.j0_moves == moves and kinds == ["probe"] * moves
    np.testing.assert_allclose(uvs.J, A, atol=1e-12)
    np.testing.assert_allclose(uvs.offset, 0.0, atol=1e-15)
    assert uvs.j0_time_s == pytest.approx(moves * 0.5)  # first probe to J0, by the injected clock


@pytest.mark.parametrize("n", [2, 3, 6])
def test_one_sided_j0_is_n_plus_one_moves_within_the_trust_region_and_the_forward_difference(n):
    rng = np.random.default_rng(n)
    A = rng.normal(size=(4, n))
    uvs = UVS(UVSSettings(), n_joints=n, d=4)
    moves = []
    while uvs.phase == "estimating":
        m = uvs.next_move()
        moves.append(m)
        uvs.observe(m.dq, A @ m.dq)
    assert len(moves) == n + 1 and uvs.j0_moves == n + 1
    assert max(np.linalg.norm(m.dq) for m in moves) <= uvs.settings.max_step + 1e-12
    np.testing.assert_allclose(uvs.J, A, atol=1e-12)
    np.testing.assert_allclose(uvs.offset, 0.0, atol=1e-15)


def test_j0_is_the_central_difference_on_a_nonlinear_map():
    uvs = UVS(UVSSettings(j0_scheme="central"), n_joints=3, d=3)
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


# pinv(J) ones chases every component at once, so near an optimum it follows J's smallest singular
# direction; the gradient step does not (measured: median 0.8 cm vs 4.3 cm from these starts).
@pytest.mark.parametrize(("rule", "median_m", "worst_m"), [("transpose", 0.015, 0.03), ("pinv", 0.06, 0.1)])
def test_reward_loop_ends_near_the_goal(rule, median_m, worst_m):
    finals, starts_m = [], []
    for q0 in starts(6, seed=1):
        uvs = UVS(UVSSettings(step_rule=rule, max_steps=200, patience=30), n_joints=3, d=3)
        trace = closed_loop(uvs, q0, reward_plant)
        assert uvs.phase == "done"
        assert_bounded(trace, uvs.settings.max_step)
        finals.append(np.linalg.norm(fk(trace.q[-1]) - X_GOAL))
        starts_m.append(np.linalg.norm(fk(q0) - X_GOAL))
    assert np.median(starts_m) > 0.1
    assert np.median(finals) < median_m, finals
    assert max(finals) < worst_m, finals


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


def test_a_bad_step_is_undone_and_halves_the_trust_region_without_probing():
    A = np.eye(3)
    uvs = UVS(UVSSettings(max_reestimates=0), n_joints=3, d=3)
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
    assert uvs.j0_moves == 4  # Broyden took the bad step's lesson: no probes


def _error_servo_after_j0(fold: bool) -> tuple[UVS, np.ndarray]:
    """An error-target UVS on f(q) = q after its J0 (J = I) and its first step, a good one, from the
    start (for fold, also fold_j0: from the staircase's end with the way back folded in), and its error there."""
    e_start = np.array([0.3, 0.0, 0.0])
    uvs = UVS(UVSSettings(target="error", tolerance=1e-3, max_reestimates=0, fold_undo=fold, fold_j0=fold),
              n_joints=3, d=3)
    uvs.set_desired(e_start)
    kinds = []
    while not kinds or kinds[-1] != "step":
        m = uvs.next_move()
        kinds.append(m.kind)
        uvs.observe(m.dq, m.dq)
        uvs.set_desired(e_start - uvs.offset)
    assert kinds == ["probe"] * (3 if fold else 4) + ["step"]
    np.testing.assert_allclose(uvs.offset, [0.05, 0, 0], atol=1e-12)  # the trust region from the start, toward the goal
    return uvs, e_start - uvs.offset


def test_a_bad_error_step_is_folded_into_the_next_step_from_the_pose_before_it():
    """fold_undo: no move of its own for the way back; the next step (half the trust region, planned
    from the pose before the bad step, where the error is known) starts from where the robot stands,
    judged against the error it was planned from. Without: undo, then step (one move more)."""
    for fold in (True, False):
        uvs, e_a = _error_servo_after_j0(fold)  # at A, where f(A) = A
        a = uvs.offset.copy()
        step = uvs.next_move()
        assert step.kind == "step" and np.linalg.norm(step.dq) == pytest.approx(0.05)
        f = a - 0.2 * step.dq  # the world disagrees for once: the error grew by a fifth of the step
        uvs.observe(step.dq, f - a)
        uvs.set_desired(e_a - (f - a))
        kinds = []
        while True:
            m = uvs.next_move()
            kinds.append(m.kind)
            if m.kind == "step":
                break
            uvs.observe(m.dq, a - f)  # the way back to A
            f = a
            uvs.set_desired(e_a)
        assert kinds == (["step"] if fold else ["return", "step"])
        assert np.linalg.norm(m.dq) <= uvs.settings.max_step + 1e-12
        there = uvs.offset + m.dq  # from here on f(q) = q again
        np.testing.assert_allclose(np.linalg.norm(there - a), 0.025, atol=1e-9)  # half the trust region from A
        assert np.dot(there - a, e_a) > 0  # toward the goal
        uvs.observe(m.dq, there - f)
        uvs.set_desired(e_a - (there - a))
        assert uvs.last_progress > 0 and uvs.status()["scale"] == 1.0  # a good step restores the trust region
        assert uvs.j0_moves == (3 if fold else 4) and uvs.step == 3


def test_a_folded_step_that_is_bad_too_goes_back_to_where_both_were_planned_from():
    uvs, e_a = _error_servo_after_j0(True)
    origin = uvs.offset.copy()
    f = origin.copy()  # the features (f(q) = q so far)
    scales = []
    for _ in range(3):
        m = uvs.next_move()
        assert m.kind == "step"
        there = uvs.offset + m.dq
        scales.append(np.linalg.norm(there - origin))  # how far from the origin it steps
        f_there = origin - 0.2 * (there - origin)  # every step from the origin makes it worse
        uvs.observe(m.dq, f_there - f)
        f = f_there
        uvs.set_desired(e_a - (f - origin))
    np.testing.assert_allclose(scales, [0.05, 0.025, 0.0125], atol=1e-9)
    assert uvs.j0_moves == 3 and uvs.step == 4


def test_folding_undos_saves_moves_on_a_rough_potential_and_ends_as_near():
    """A learned potential's error: per camera, distance to the goal in its image plane plus a ripple
    of a few millimetres, so about half the steps near the goal overshoot. Folding each undo into the
    next step saves a move per bad step, and ends no further from the goal."""
    planes = [np.array([[1.0, 0, 0], [0, 0, 1]]), np.array([[0, 1.0, 0], [0, 0, 1]])]

    def err(q: np.ndarray) -> np.ndarray:
        x = fk(q) - X_GOAL
        ripple = 0.3 * np.sin(300 * x[0]) * np.sin(250 * x[1] + 1) * np.sin(280 * x[2])
        return np.array([20 * np.linalg.norm(p @ x) + ripple for p in planes])

    moves, within = {}, {}
    for fold in (False, True):
        moves[fold], within[fold] = 0, 0
        for q0 in starts(20, seed=3):
            uvs = UVS(UVSSettings(target="error", tolerance=0.0, optimum_error=0.4, max_steps=60, fold_undo=fold), 3, 2)
            trace = closed_loop(uvs, q0, lambda a, b: err(a) - err(b), error=err)
            assert_bounded(trace, uvs.settings.max_step)
            moves[fold] += len(trace.moves)
            within[fold] += np.linalg.norm(fk(trace.q[-1]) - X_GOAL) < 0.01
    assert moves[True] < 0.9 * moves[False], moves
    assert within[True] >= within[False], within


def test_backtrack_retries_a_bad_step_at_half_length_along_the_same_line_then_reprobes():
    """A step past the optimum says the step was long: with backtrack the retry is the same step
    halved (J untouched, no probes); only a second bad step in a row re-probes J (refine)."""
    A = np.eye(3)
    uvs = UVS(UVSSettings(refine=True, backtrack=True), n_joints=3, d=3)
    while uvs.phase == "estimating":
        m = uvs.next_move()
        uvs.observe(m.dq, A @ m.dq)
    probes = uvs.j0_moves
    step = uvs.next_move()
    uvs.observe(step.dq, -(A @ step.dq))  # bad
    undo = uvs.next_move()
    uvs.observe(undo.dq, -(A @ undo.dq))
    retry = uvs.next_move()
    assert retry.kind == "step" and uvs.j0_moves == probes
    np.testing.assert_allclose(retry.dq, 0.5 * step.dq, atol=1e-12)
    uvs.observe(retry.dq, -(A @ retry.dq))  # bad again
    undo = uvs.next_move()
    uvs.observe(undo.dq, -(A @ undo.dq))
    assert uvs.next_move().kind == "probe"  # now J is re-measured at the halved scale


def test_a_step_that_leaves_a_view_is_undone_shorter_and_too_many_stop_lost_view():
    A = np.eye(3)
    uvs = UVS(UVSSettings(max_reestimates=0, unseen_steps=2), n_joints=3, d=3)
    while uvs.phase == "estimating":
        m = uvs.next_move()
        uvs.observe(m.dq, A @ m.dq)
    q = np.zeros(3)
    for n in (1, 2, 3):
        step = uvs.next_move()
        assert step.kind == "step" and np.linalg.norm(step.dq) == pytest.approx(0.05 / 2 ** (n - 1))
        uvs.unseen(step.dq)  # the object left a view: no reward to learn from, no Broyden update
        q = q + step.dq
        back = uvs.next_move()
        assert back.kind == "return"
        np.testing.assert_allclose(back.dq, -step.dq, atol=1e-12)
        uvs.observe(back.dq, A @ back.dq)
        q = q + back.dq
        if n < 3:
            assert uvs.phase == "servoing" and uvs.stop_reason is None
    assert uvs.next_move() is None and uvs.stop_reason == "lost_view"  # the third is one more than allowed
    np.testing.assert_allclose(q, 0.0, atol=1e-12)  # back where the object was seen
    assert uvs.j0_moves == 4
    with pytest.raises(ProtocolError):
        uvs.unseen(np.zeros(3))  # no pending move


def saturating_plant(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Like a learned task function: +-1 for any move of probe size, the sign right."""
    return np.tanh(40.0 * (progress_reward(q_b) - progress_reward(q_a)))


@pytest.mark.parametrize("refine", [False, True])
def test_a_saturating_reward_ends_near_its_optimum(refine):
    finals = []
    for q0 in starts(6, seed=3):
        uvs = UVS(UVSSettings(refine=refine, max_steps=60, patience=60, min_scale=0.05), n_joints=3, d=3)
        trace = closed_loop(uvs, q0, saturating_plant)
        assert uvs.phase == "done"
        assert_bounded(trace, uvs.settings.max_step)
        finals.append(np.linalg.norm(fk(trace.q[-1]) - X_GOAL))
    assert np.median(finals) < 0.015, finals  # measured 1.3 cm both ways, from 10-20 cm


def _step_until_bad_at_min_scale(uvs, A, good_steps=2):
    """Probes see A; `good_steps` steps see A, every later step goes wrong. Until the check starts."""
    steps, probes = 0, []
    while uvs.reestimates == 0:
        m = uvs.next_move()
        if m.kind == "step":
            steps += 1
        elif m.kind == "probe":
            probes.append(float(np.linalg.norm(m.dq)))
        sign = -1.0 if m.kind == "step" and steps > good_steps else 1.0
        uvs.observe(m.dq, sign * (A @ m.dq))
    return steps, probes


@pytest.mark.parametrize(("refine", "reprobe_after", "probe_scales"), [
    (False, 1, (1,)),  # Broyden alone after J0
    (True, 1, (1, 0.5, 0.25)),  # refine re-probes J one-sided (n + 1 moves) at each halved scale
    (True, 2, (1, 0.25)),  # ... only after a second bad step in a row
])
def test_bad_steps_down_to_min_scale_return_to_the_best_pose_and_check_it(refine, reprobe_after, probe_scales):
    A = np.eye(3)
    uvs = UVS(UVSSettings(refine=refine, min_scale=0.25, reprobe_after=reprobe_after), n_joints=3, d=3)
    steps, probes = _step_until_bad_at_min_scale(uvs, A)
    assert steps == 2 + 3  # bad at scales 1, 0.5, 0.25; the scale would fall under min_scale
    p = uvs.settings.probe
    np.testing.assert_allclose(probes, [s * x for s in probe_scales for x in [p] * 3 + [p * 3**0.5]])
    np.testing.assert_allclose(uvs.offset, uvs.best_offset, atol=1e-12)  # back at the best pose
    check, x = [], np.zeros(3)
    while uvs.phase == "estimating":  # every probe away from here scores lower: an optimum
        m = uvs.next_move()
        check.append(m)
        uvs.observe(m.dq, np.full(3, np.abs(x).sum() - np.abs(x + m.dq).sum()))
        x = x + m.dq
    assert [m.kind for m in check] == ["probe"] * 9  # central, full amplitude: resolvable
    split = {"j0": 4, "check": 9} | ({"reprobe": 4 * (len(probe_scales) - 1)} if len(probe_scales) > 1 else {})
    assert uvs.probe_kinds == split and sum(split.values()) == uvs.j0_moves
    assert np.linalg.norm(check[0].dq) == pytest.approx(p)
    assert uvs.stop_reason == "converged" and uvs.next_move() is None
    np.testing.assert_allclose(uvs.offset, uvs.best_offset, atol=1e-12)


def test_a_check_that_finds_a_better_direction_takes_its_j_and_goes_on():
    A = np.eye(3)
    uvs = UVS(UVSSettings(min_scale=0.25, refine=True), n_joints=3, d=3)
    _step_until_bad_at_min_scale(uvs, A)
    B = np.array([[0.0, 2.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    while uvs.phase == "estimating":
        m = uvs.next_move()
        uvs.observe(m.dq, B @ m.dq)
    assert uvs.phase == "servoing" and uvs.reestimates == 1
    np.testing.assert_allclose(uvs.J, B, atol=1e-12)
    assert uvs.next_move().kind == "step"


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    rule=st.sampled_from(["transpose", "pinv"]),
    scheme=st.sampled_from(["one_sided", "central"]),
    max_step=st.floats(0.01, 0.3),
    gain=st.floats(0.1, 5.0),
    rank=st.integers(0, 3),
)
def test_every_move_stays_in_the_trust_region(seed, rule, scheme, max_step, gain, rank):
    rng = np.random.default_rng(seed)
    A = rng.normal(scale=rng.uniform(1e-3, 1e3), size=(3, rank)) @ rng.normal(size=(rank, 3))
    s = UVSSettings(
        step_rule=rule,
        j0_scheme=scheme,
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
    assert uvs.reestimates == 2 and uvs.j0_moves == 3 * 4  # one-sided J0: n + 1 moves each (no step to fold into)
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
    for _ in range(4):  # the J0 staircase and its way back
        m = e_uvs.next_move()
        e_uvs.observe(m.dq, np.ones(2))
    with pytest.raises(ProtocolError, match="set_desired"):
        e_uvs.next_move()


# ------------------------------------------------------------------------------------ stopping


def test_converged_when_started_at_the_reward_optimum():
    uvs = UVS(UVSSettings(j0_scheme="central"), 3, 3)
    trace = closed_loop(uvs, Q_GOAL.copy(), reward_plant)
    assert uvs.stop_reason == "converged" and uvs.step == 0 and len(trace.moves) == 9
    np.testing.assert_allclose(trace.q[-1], Q_GOAL)


def test_one_sided_start_at_the_optimum_converges_there_after_a_check():
    # One-sided probes cannot tell an optimum; the bad steps and one check at the start can.
    uvs = UVS(UVSSettings(), 3, 3)
    trace = closed_loop(uvs, Q_GOAL.copy(), reward_plant)
    assert uvs.stop_reason == "converged" and uvs.reestimates == 1
    np.testing.assert_allclose(trace.q[-1], Q_GOAL, atol=1e-12)
    assert len(trace.moves) <= 4 + 2 * 4 + 9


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
    kinds = [m.kind for m in trace.moves[4:]]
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
    assert uvs.reestimates == 2 and uvs.j0_moves == 4 + 2 * 9  # J0, then two checks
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


@pytest.mark.parametrize("views", [1, 2])
def test_when_the_object_leaves_a_view_the_servo_returns_to_the_best_pose_and_stops(views):
    """Past a radius the cameras see nothing (the object left their views): the rewards are exactly 0."""
    A = np.eye(3)

    def plant(q_a, q_b):
        r = A @ (q_b - q_a) if np.linalg.norm(q_b) <= 0.12 else np.zeros(3)
        return np.tile(r, views)

    uvs = UVS(UVSSettings(max_steps=30, patience=30), n_joints=3, d=3 * views, views=views)
    trace = closed_loop(uvs, np.zeros(3), plant)  # rewards keep saying "more of the same": out it goes
    assert uvs.stop_reason == "lost_view"
    first_out = next(i for i, q in enumerate(trace.q[1:]) if np.linalg.norm(q) > 0.12)
    assert all(m.kind == "return" for m in trace.moves[first_out + 1:])
    assert max(np.linalg.norm(q) for q in trace.q) < 0.12 + uvs.settings.max_step + 1e-9
    np.testing.assert_allclose(trace.q[-1], uvs.best_offset, atol=1e-12)
    assert np.linalg.norm(trace.q[-1]) <= 0.12  # it ends where the object is seen
    assert_bounded(trace, uvs.settings.max_step)


def test_lost_view_from_the_caller_returns_to_the_best_pose():
    A = np.eye(2, 3) * 100
    uvs = UVS(UVSSettings(target="error", tolerance=0.5), 3, 2)
    q = np.zeros(3)
    while uvs.phase == "estimating":
        uvs.set_desired(np.array([20.0, 0.0]) - A @ q)
        m = uvs.next_move()
        q = q + m.dq
        uvs.observe(m.dq, A @ m.dq)
    uvs.set_desired(np.array([20.0, 0.0]) - A @ q)
    m = uvs.next_move()
    assert m.kind == "step"
    uvs.lost_view(m.dq)  # the features vanished after this step
    q = q + m.dq
    back = uvs.next_move()
    assert back.kind == "return"
    q = q + back.dq
    np.testing.assert_allclose(q, 0.0, atol=1e-12)  # the start, the best pose seen
    uvs.observe(back.dq, -(A @ back.dq))
    assert uvs.next_move() is None and uvs.stop_reason == "lost_view"


def test_no_convergence_claim_while_the_desired_features_are_invalid():
    A = np.eye(2, 3) * 100
    f_goal = np.array([10.0, -20.0])
    for valid_from in (0, 10_000):
        uvs = UVS(UVSSettings(target="error", tolerance=0.5, max_steps=20), 3, 2)
        q, moves = np.zeros(3), 0
        while True:
            uvs.set_desired(f_goal - A @ q, valid=moves >= valid_from)
            m = uvs.next_move()
            if m is None:
                break
            q, moves = q + m.dq, moves + 1
            uvs.observe(m.dq, A @ m.dq)
        assert np.linalg.norm(f_goal - A @ q) < 0.5  # it servos toward the provisional goal either way
        assert uvs.stop_reason == ("converged" if valid_from == 0 else "goal_unverified")


def test_an_unreachable_error_is_no_convergence_and_ends_at_the_best_pose():
    """Features of 2 points, but the robot moves them only along one line: a floor at ||e|| = 10."""
    A = np.array([[100.0, 0.0, 0.0], [100.0, 0.0, 0.0]])
    f_goal = np.array([10.0, -10.0])
    uvs = UVS(UVSSettings(target="error", tolerance=1.0, max_reestimates=1), 3, 2)
    trace = closed_loop(uvs, np.array([0.05, 0.0, 0.0]), lambda a, b: A @ (b - a), error=lambda q: f_goal - A @ q)
    assert uvs.stop_reason in ("no_progress", "singular_jacobian")  # J maps e to no motion there
    assert abs(trace.q[-1][0]) < 1e-3  # the least ||e||
    assert len(trace.moves) < 30


@pytest.mark.parametrize("optimum", [15.0, 12.0])
def test_an_error_optimum_within_its_tolerance_converges_at_the_best_pose(optimum):
    """The floor of ||e|| = 10 (one view, 2 components; 10 x sqrt(2) = 14.1 at the best pose): where
    nothing gains any more, optimum_error decides between converged (at the best pose) and no_progress."""
    A = np.array([[100.0, 0.0, 0.0], [100.0, 0.0, 0.0]])
    f_goal = np.array([10.0, -10.0])
    uvs = UVS(UVSSettings(target="error", tolerance=1.0, max_reestimates=1, optimum_error=optimum), 3, 2)
    trace = closed_loop(uvs, np.array([0.05, 0.0, 0.0]), lambda a, b: A @ (b - a), error=lambda q: f_goal - A @ q)
    floor = np.linalg.norm(f_goal)
    if optimum < floor:
        assert uvs.stop_reason in ("no_progress", "singular_jacobian")
    else:
        assert uvs.stop_reason == "converged"
    assert abs(trace.q[-1][0]) < 1e-3  # the least ||e||, either way


def test_an_error_optimum_is_not_converged_while_the_desired_features_are_invalid():
    A = np.array([[100.0, 0.0, 0.0], [100.0, 0.0, 0.0]])
    f_goal = np.array([10.0, -10.0])
    uvs = UVS(UVSSettings(target="error", tolerance=1.0, max_reestimates=1, optimum_error=50.0), 3, 2)
    q = np.array([0.05, 0.0, 0.0])
    for _ in range(200):
        if uvs.phase != "done":
            uvs.set_desired(f_goal - A @ q, valid=False)
        m = uvs.next_move()
        if m is None:
            break
        uvs.observe(m.dq, A @ m.dq)
        q = q + m.dq
    assert uvs.stop_reason != "converged"


def test_a_warm_start_is_checked_by_one_move_and_trusted_when_it_holds():
    A = np.array([[2.0, -1.0, 0.5], [0.0, 3.0, 1.0], [1.0, 1.0, 1.0]])
    uvs = UVS(UVSSettings(), 3, 3, warm_J=A * 1.3)  # right direction, wrong size: Broyden fixes that
    m = uvs.next_move()
    assert m.kind == "probe" and uvs.phase == "estimating"
    uvs.observe(m.dq, A @ m.dq)
    assert uvs.phase == "servoing" and uvs.j0_source == "warm" and uvs.j0_moves == 1
    assert uvs.next_move().kind == "step"


def test_a_wrong_warm_start_is_undone_and_j0_probed_afresh():
    A = np.array([[2.0, -1.0, 0.5], [0.0, 3.0, 1.0], [1.0, 1.0, 1.0]])
    uvs = UVS(UVSSettings(), 3, 3, warm_J=-A)  # another robot's sign convention
    m = uvs.next_move()
    uvs.observe(m.dq, A @ m.dq)  # the reward fell
    undo = uvs.next_move()
    assert undo.kind == "return"
    np.testing.assert_allclose(undo.dq, -m.dq)
    uvs.observe(undo.dq, A @ undo.dq)
    kinds = []
    while uvs.phase == "estimating":
        p = uvs.next_move()
        kinds.append(p.kind)
        uvs.observe(p.dq, A @ p.dq)
    assert kinds == ["probe"] * 4 and uvs.j0_source == "probes" and uvs.j0_moves == 5
    np.testing.assert_allclose(uvs.J, A, atol=1e-12)
    with pytest.raises(InvalidObservation, match="warm-start J"):
        UVS(UVSSettings(), 3, 3, warm_J=np.ones((2, 3)))


def test_one_blind_view_alone_is_no_lost_view():
    """A move along one camera's ray may change none of its pixels: the other view still decides."""
    uvs = UVS(UVSSettings(max_steps=5, patience=5), n_joints=3, d=6, views=2)
    trace = closed_loop(uvs, np.zeros(3), lambda a, b: np.concatenate([np.eye(3) @ (b - a), np.zeros(3)]))
    assert uvs.stop_reason == "max_steps" and [m.kind for m in trace.moves[4:]] == ["step"] * 5


# ------------------------------------------------------------------------- goal gap (reward target)

SHARPNESS = 2000.0  # saturating_plant's potential: tanh(40 * 50 * ||x - x*||^2)


def goal_gap(q: np.ndarray) -> np.ndarray:
    """R(q -> goal) of saturating_plant's potential: 0 at the goal, near 1 a few cm out."""
    return np.full(3, np.tanh(SHARPNESS * float(np.sum((fk(q) - X_GOAL) ** 2))))


def test_a_goal_gap_stops_converged_within_its_tolerance_and_sooner():
    """With R(here -> goal) the servo knows when it is done: every run ends converged where the gap
    is within tolerance (here: within 1 cm), with fewer moves than the probe-checked stop."""
    tol = 0.2
    radius = float(np.sqrt(np.arctanh(tol) / SHARPNESS))  # where the gap reaches the tolerance: 1.0 cm
    with_gap, without = [], []
    for q0 in starts(6, seed=3):
        s = UVSSettings(refine=True, max_steps=60, patience=60, min_scale=0.05, goal_tolerance=tol)
        uvs = UVS(s, n_joints=3, d=3)
        trace = closed_loop(uvs, q0, saturating_plant, to_goal=goal_gap)
        assert uvs.stop_reason == "converged"
        assert np.linalg.norm(fk(trace.q[-1]) - X_GOAL) <= radius + 1e-9
        assert_bounded(trace, s.max_step)
        with_gap.append(len(trace.moves))
        plain = UVS(s, n_joints=3, d=3)
        without.append(len(closed_loop(plain, q0, saturating_plant).moves))
    assert np.median(with_gap) < np.median(without), (with_gap, without)


def test_a_gap_within_tolerance_is_checked_by_probes_before_converged():
    """A robot's view of the goal need not score the demos' goal level: here the gap reaches the
    tolerance 4 cm out. Alone it stops the servo there; with the gap check the probes around that
    pose still improve, so the servo goes on and claims converged nearer the reward's optimum."""
    tol = 0.2

    def wide_gap(q):  # 4 times wider than saturating_plant's peak
        return np.full(3, np.tanh(SHARPNESS / 16 * float(np.sum((fk(q) - X_GOAL) ** 2))))

    ends = {True: [], False: []}
    for q0 in starts(6, seed=3):
        for check in (True, False):
            s = UVSSettings(refine=True, gap_check=check, max_steps=60, patience=60, min_scale=0.05, goal_tolerance=tol)
            uvs = UVS(s, n_joints=3, d=3)
            trace = closed_loop(uvs, q0, saturating_plant, to_goal=wide_gap)
            assert uvs.stop_reason == "converged"
            assert_bounded(trace, s.max_step)
            ends[check].append(float(np.linalg.norm(fk(trace.q[-1]) - X_GOAL)))
    assert np.median(ends[False]) > 0.02, ends  # the gap alone: centimetres short
    assert np.median(ends[True]) < 0.6 * np.median(ends[False]), ends


Q_FALSE = Q_GOAL + np.array([0.12, 0.0, 0.0])  # the base turned: the gripper about 8 cm off
X_FALSE = fk(Q_FALSE)


def two_peaks(q: np.ndarray) -> float:
    """A potential with its maximum at the goal and a lower, false peak 8 cm off."""
    assert 0.07 < np.linalg.norm(X_FALSE - X_GOAL) < 0.09
    x = fk(q)
    return max(1.0 - 400.0 * float(np.sum((x - X_GOAL) ** 2)), 0.6 - 400.0 * float(np.sum((x - X_FALSE) ** 2)))


def test_an_optimum_whose_goal_gap_is_large_is_a_local_optimum_not_converged():
    """The learned check's false `converged` far out (a local optimum of the field): the goal gap
    tells it apart. Started on the false peak, without gaps the run claims converged there."""
    q0 = Q_FALSE.copy()
    plant = lambda a, b: np.full(3, np.tanh(5.0 * (two_peaks(b) - two_peaks(a))))  # noqa: E731
    gap = lambda q: np.full(3, np.tanh(5.0 * (two_peaks(Q_GOAL) - two_peaks(q))))  # noqa: E731
    s = UVSSettings(j0_scheme="central", probe=0.01, max_step=0.02, escapes=0)  # no escape: see below
    plain = UVS(s, n_joints=3, d=3)
    closed_loop(plain, q0, plant)
    assert plain.stop_reason == "converged"  # the false claim the gap prevents
    uvs = UVS(s, n_joints=3, d=3)
    trace = closed_loop(uvs, q0, plant, to_goal=gap)
    assert uvs.stop_reason == "local_optimum"
    assert np.linalg.norm(fk(trace.q[-1]) - X_FALSE) < 0.01  # it stays at the best place it found


def test_an_escape_from_a_local_optimum_goes_on_from_beyond_it_or_stops_where_it_was():
    """With one escape allowed, the servo that would stop local_optimum on the false peak looks
    0.1 rad out along each joint, goes on from the end of smallest gap (toward the true peak) and
    converges at the goal. An escape too short to see past the false peak changes nothing but
    the moves: back to the false peak, local_optimum."""
    plant = lambda a, b: np.full(3, np.tanh(5.0 * (two_peaks(b) - two_peaks(a))))  # noqa: E731
    gap = lambda q: np.full(3, np.tanh(5.0 * (two_peaks(Q_GOAL) - two_peaks(q))))  # noqa: E731
    s = UVSSettings(j0_scheme="central", probe=0.01, max_step=0.02, escapes=1, escape_reach=0.1)
    uvs = UVS(s, n_joints=3, d=3)
    trace = closed_loop(uvs, Q_FALSE.copy(), plant, to_goal=gap)
    assert uvs.stop_reason == "converged" and uvs.escapes_used == 1
    assert np.linalg.norm(fk(trace.q[-1]) - X_GOAL) < 0.01
    assert_bounded(trace, s.max_step)
    short = UVS(s.model_copy(update={"escape_reach": 0.03}), n_joints=3, d=3)
    trace = closed_loop(short, Q_FALSE.copy(), plant, to_goal=gap)
    assert short.stop_reason == "local_optimum" and short.escapes_used == 1
    assert np.linalg.norm(fk(trace.q[-1]) - X_FALSE) < 0.01
    assert_bounded(trace, s.max_step)


def test_an_optimum_at_the_goal_converges_though_its_gap_sits_above_the_goal_tolerance():
    """A robot's view of the goal need not score the demos' goal level: here every pose's gap is 0.3
    more than the truth, so the gap never falls under goal_tolerance 0.2. At the goal the check finds
    no better probe: with the optimum tolerance (0.4) that is converged, there and without an escape;
    with it at the goal tolerance the run escapes, comes back and stops local_optimum at the same place."""
    plant = lambda a, b: np.full(3, np.tanh(5.0 * (two_peaks(b) - two_peaks(a))))  # noqa: E731
    gap = lambda q: np.full(3, min(1.0, 0.3 + np.tanh(5.0 * (two_peaks(Q_GOAL) - two_peaks(q)))))  # noqa: E731
    q0 = Q_GOAL + np.array([0.0, 0.03, -0.03])
    s = UVSSettings(j0_scheme="central", probe=0.01, max_step=0.02, escapes=1, escape_reach=0.1)
    uvs = UVS(s, n_joints=3, d=3)
    trace = closed_loop(uvs, q0.copy(), plant, to_goal=gap)
    assert uvs.stop_reason == "converged" and uvs.escapes_used == 0
    assert np.linalg.norm(fk(trace.q[-1]) - X_GOAL) < 0.01
    strict = UVS(s.model_copy(update={"optimum_tolerance": 0.2}), n_joints=3, d=3)
    trace_strict = closed_loop(strict, q0.copy(), plant, to_goal=gap)
    assert strict.stop_reason == "local_optimum" and strict.escapes_used == 1
    assert np.linalg.norm(fk(trace_strict.q[-1]) - X_GOAL) < 0.01 and len(trace_strict.q) > len(trace.q)
    far = UVS(s.model_copy(update={"escapes": 0}), n_joints=3, d=3)  # the false peak's gap is beyond it
    closed_loop(far, Q_FALSE.copy(), plant, to_goal=gap)
    assert far.stop_reason == "local_optimum"


def test_goal_gaps_are_checked_like_observations():
    uvs = UVS(UVSSettings(), n_joints=3, d=3)
    with pytest.raises(InvalidObservation, match="goal gap"):
        uvs.set_goal_gap([0.1, np.nan, 0.1])
    with pytest.raises(InvalidObservation, match="goal gap"):
        uvs.set_goal_gap([0.1, 0.1])
    m = uvs.next_move()
    with pytest.raises(ProtocolError):
        uvs.set_goal_gap([0.1] * 3)  # mid-move: the gap comes with the observation
    with pytest.raises(InvalidObservation, match="goal gap"):
        uvs.observe(m.dq, np.zeros(3), [np.inf] * 3)
    err = UVS(UVSSettings(target="error"), n_joints=3, d=4)
    with pytest.raises(ProtocolError):
        err.set_goal_gap([0.0] * 4)


def test_a_staircase_without_its_return_probes_less_and_ends_as_near():
    """j0_return off: each one-sided J0 (the first and every re-probe) is n moves, the servo going on from
    the staircase's end; every run still ends converged within the gap's tolerance, with fewer probes."""
    tol = 0.2
    radius = float(np.sqrt(np.arctanh(tol) / SHARPNESS))
    probes = {True: 0, False: 0}
    for q0 in starts(8, seed=5):
        for back in (True, False):
            s = UVSSettings(refine=True, j0_return=back, max_steps=60, patience=60, min_scale=0.05, goal_tolerance=tol)
            uvs = UVS(s, n_joints=3, d=3)
            trace = closed_loop(uvs, q0, saturating_plant, to_goal=goal_gap)
            assert uvs.stop_reason == "converged" and np.linalg.norm(fk(trace.q[-1]) - X_GOAL) <= radius + 1e-9
            assert_bounded(trace, s.max_step)
            first = [m.kind for m in trace.moves[:4]]
            assert first == (["probe"] * 4 if back else ["probe"] * 3 + ["step"])
            probes[back] += sum(m.kind == "probe" for m in trace.moves)
    assert probes[False] < probes[True], probes


def test_the_staircase_without_return_measures_the_same_j_on_a_linear_map():
    A = np.array([[1.0, 0.5, 0.0], [0.0, 2.0, -1.0], [0.3, 0.0, 1.5]])
    uvs = UVS(UVSSettings(target="error", j0_return=False), n_joints=3, d=3)
    uvs.set_desired(np.ones(3))
    moves = []
    while uvs.phase == "estimating":
        m = uvs.next_move()
        moves.append(m)
        uvs.observe(m.dq, A @ m.dq)
    assert len(moves) == 3 and all(m.kind == "probe" for m in moves)
    np.testing.assert_allclose(uvs.J, A, atol=1e-9)
    np.testing.assert_allclose(uvs.offset, 0.02 * np.ones(3))  # it stays where the staircase ended


def test_steps_sized_by_the_goal_gap_end_converged_with_fewer_moves():
    """step_to_gap: near the goal (gap off tanh's flat end) a step is the move whose predicted reward
    matches the gap, shorter than the trust region, so it overshoots less; every run still ends
    converged within the gap's tolerance, in fewer moves over the starts than fixed-length steps."""
    tol = 0.2
    radius = float(np.sqrt(np.arctanh(tol) / SHARPNESS))
    moves = {True: 0, False: 0}
    short_steps = 0
    for q0 in starts(12, seed=5):
        for sized in (True, False):
            s = UVSSettings(refine=True, step_to_gap=sized, max_steps=60, patience=60, goal_tolerance=tol)
            uvs = UVS(s, n_joints=3, d=3)
            trace = closed_loop(uvs, q0, saturating_plant, to_goal=goal_gap)
            assert uvs.stop_reason == "converged" and np.linalg.norm(fk(trace.q[-1]) - X_GOAL) <= radius + 1e-9
            assert_bounded(trace, s.max_step)
            moves[sized] += len(trace.moves)
            if sized:  # steps under every scale's trust region happen only when sized by the gap
                short_steps += sum(m.kind == "step" and np.linalg.norm(m.dq) < s.max_step * s.min_scale * 0.99
                                   for m in trace.moves)
    assert short_steps > 0
    assert moves[True] < moves[False], moves


def test_a_saturated_goal_gap_leaves_the_step_at_the_trust_region():
    """Far out the gap rounds to 1 and says nothing of the distance: the step is the trust region's length."""
    A = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) * 50.0
    for gap, longest in ((1.0, True), (0.3, False)):
        uvs = UVS(UVSSettings(step_to_gap=True), n_joints=3, d=3)
        uvs.set_goal_gap(np.full(3, gap))
        while (m := uvs.next_move()).kind == "probe":
            uvs.observe(m.dq, A @ m.dq, to_goal=np.full(3, gap))
        assert m.kind == "step"
        assert np.isclose(np.linalg.norm(m.dq), uvs.settings.max_step) == longest
