"""Uncalibrated visual servoing (UVS) as a pure state machine: no bus, no clock of its own.

(The longest file: one automaton whose phases share the Jacobian, the trust region and the best
pose; split by phase, each rule would read state kept in another file. Most of its length is
this docstring and the settings' documentation.)

The caller drives it::

    uvs = UVS(UVSSettings(), n_joints=3, d=3)
    while (move := uvs.next_move()) is not None:
        applied = robot.move_by(move.dq)          # what the robot really applied, after clamping
        uvs.observe(applied, r)                   # r: observation caused by exactly that move

Two ways of targeting, one class (``UVSSettings.target``):

- ``"reward"`` (learned task function, the paper): r is the reward vector R(a -> b) of the state
  change the move caused. A task function with T(0) = 0 gives R ~ J dq, and the desired change is
  R_max = ones(d).
- ``"error"`` (engineered point-to-point UVS): r is the feature change f(b) - f(a) ~ J dq and the
  desired change is the current error e = f* - f, given by ``set_desired(e)`` before ``next_move()``
  (between calls the error is predicted exactly as e - r, which holds while f* stands still).

r stacks ``views`` equal blocks (one per camera). A servo step of probe size after which no view saw
any change (every component (near) zero: an object-centred task function without the object)
means the object left the views.

Phases: ``estimating`` (probe moves: J0, a warm-start check or a convergence check), ``servoing``
(steps, Broyden updates, undos), ``done`` (``stop_reason`` says why; ``next_move()`` returns None).

Probes cost robot time (about a second a move on a real arm), so the servo probes as little as
the evidence allows:

- **J0** (``j0_scheme``): ``"one_sided"`` (default) moves +p along each joint axis in turn, a
  staircase, then back to the start in one move (n + 1 moves; n + 1 observations of n columns,
  least squares): forward differences, the start is reached again (error target, ``fold_j0``:
  the way back is folded into the first step, as a bad step's is below). ``"central"`` moves -p, +2p,
  -p along each axis (3n moves, the central difference), ``"random"`` the same along a seeded
  random orthonormal basis.
- **Warm start**: a J0 from the last run (same robot and cameras) is checked by one move, a step
  along its direction: trusted when that step makes progress and the observed change points where
  J predicted (cosine >= ``warm_cos``); otherwise the move is undone and J0 probed afresh.
  (``run_servo`` offers one only to the error target, and only from a run that converged: a
  learned reward's J0 is the direction to the goal from where it was probed.)
- **Broyden instead of re-probing**: every move with an observation updates J by the rank-1 secant
  rule J += alpha (r - J dq) dq^T / (dq^T dq), a bad step too (it tells where J is wrong). A bad
  step (progress under ``r_thres``) is undone (a ``"return"`` move) and the trust region halved;
  a good step grows it back (times ``grow``, at most 1). For the error target (``fold_undo``) the
  way back is no move of its own: e is additive, so the error where the bad step began is known and
  the next step is planned from there and taken from where the robot stands, in one move (J also
  learns the way back's secant, known without making it). For the error target, when even J's
  least-squares step would remove less than 10% of the error, J cannot reach the goal from here
  (it is wrong, or this is a local minimum): J0 is re-probed at the best pose instead of creeping.
- **Re-probe only when a check fails, at the scale that failed**: with ``refine`` (reward target) a
  bad step is that check: J is re-probed one-sided at the halved scale (n + 1 moves). Once the
  trust region would fall under ``min_scale`` the servo returns to the best pose and (reward
  target) checks it with central probes of the full amplitude ``probe`` (smaller ones fall under a
  learned task function's resolution, where a region it does not know looks flat): if no probe
  move away from it scores a mean reward above ``converge_progress`` in any view, the pose is an
  optimum of the task function at the probe scale: ``converged``. Otherwise J is taken from those
  probes and the servo goes on. For the error target J0 is re-probed at the best pose. Checks and
  error-target re-probes are capped by ``max_reestimates``; after that ``no_progress``.

Servo step (bounded by the trust region ``max_step`` on ||dq||, times the scale; for the reward
target the step is always that long, as R_max = ones asks for more change than any move gives and
a saturating learned R's J holds a direction, not a size; with ``step_to_gap`` and a goal gap off
tanh's flat end, the desired change is the gap instead, so steps shorten near the goal):

- ``"pinv"``: dq = gain * J^+ desired with a damped pseudo-inverse (damped least squares, damping
  relative to the largest singular value, so a singular or tiny J gives no giant step): the
  paper's step, kept as the reference.
- ``"transpose"``: dq = gain * t * J^T desired with t = ||g||^2 / ||J g||^2, g = J^T desired: the
  exact minimiser of ||desired - J dq|| along the gradient (the Cauchy point), so the gain has the
  same meaning as for pinv and J's units (reward/rad, px/rad) do not matter.

A learned task function trains only the mean of its vector, so J is nearly rank 1 and pinv follows
its noisy smallest singular direction (measured 71-92 degrees off the goal, the gradient step
33-37), which is why ``transpose`` is the default.

A step's *progress* is mean(r) (reward target) or the relative error reduction
(||e|| - ||e - r||) / ||e|| (error target). The *score* of a pose, the controller's own evidence
of how good it is, is the accumulated mean reward (reward target; with goal gaps the views' mean gap
decides first, being absolute where the accumulated reward drifts, unless both poses' gaps sit on
tanh's flat end) or -||e|| (error target); the
best pose is the servo pose (start, steps, trusted checks) with the highest score.

Stopping rules:

- ``converged``: reward target with goal gaps (a task function that knows its goal level gives
  R(here -> goal) with every observation): every view's gap is within ``goal_tolerance`` (with
  ``gap_check``, and a check around the pose then finds no better probe, or no check is left); without
  them, a check found no improving probe (above); error target: every
  view's point error ||e_view|| <= ``tolerance`` (pixels) while the desired features are valid
  (``set_desired(e, valid=False)`` says they are not yet, e.g. the target is occluded). A local
  minimum of ||e|| is no success: it ends by ``no_progress``.
- ``goal_unverified``: error target: within tolerance of desired features that are not valid (a
  guess): where the servo was asked to go, but nothing says it is the goal.
- ``local_optimum``: reward target with goal gaps: a check found no improving probe, but the goal gap
  says there is more to gain (a false optimum of the task function, not the goal).
- ``lost_view``: the object left the views (all blind after a probe-size step), or a view (the caller's
  ``lost_view()`` when its features vanished): back to the best pose, then stop.
- ``singular_jacobian``: J (nearly) zero, or it maps the desired change to no motion, and no
  re-estimate is left.
- ``max_steps``: ``max_steps`` servo steps taken.
- ``no_progress``: ``patience`` servo steps without the score improving by more than
  ``min_improvement``, or no check/re-probe left.
- ``stopped``: the caller called ``stop()``.

With ``return_to_best`` every stop but ``converged`` and ``stopped`` first moves back (``"return"``
moves, each within the trust region) to the best pose, so a run ends at the best place it saw.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

Phase = Literal["estimating", "servoing", "done"]
MoveKind = Literal["probe", "step", "return"]
StopReason = Literal["converged", "goal_unverified", "local_optimum", "lost_view", "singular_jacobian", "max_steps",
                     "no_progress", "stopped"]

# Applied moves shorter than this carry no direction information (e.g. a joint at its limit).
_MIN_MOVE = 1e-9
# A view whose reward components are all under this after a probe-size move saw no change at all
# (an unchanged input gives exactly T(0) = 0; a real change, however small, gives more):
# the object left it (or an object-centred input hides it).
_BLIND_R = 1e-6
# Within this share of the trust region of a pose the robot is at it (no return move for less).
_AT_POSE = 0.01
# A Jacobian whose largest singular value is under this is treated as zero.
_ZERO_J = 1e-12
# A goal gap R(here -> goal) above this sits on tanh's flat end, where it no longer orders poses (a
# few cm out float32 rounds it to 1): there the accumulated reward decides which pose is best.
_GAP_SATURATED = 0.99
_PROBING = ("j0", "check", "warm", "escape")  # plan purposes that measure (phase estimating, probe time)
# Error target: when even the least-squares step of J would cut the error by less than this share,
# J cannot reach the goal from here (it is wrong, or this is a local minimum of ||e||): re-probe
# instead of creeping.
_MIN_PREDICTED = 0.1


class UVSError(Exception):
    """Base class of the errors raised by the UVS state machine."""


class InvalidObservation(UVSError, ValueError):
    """An observation, applied move, desired vector or warm-start J is NaN/inf or has the wrong shape."""


class ProtocolError(UVSError, RuntimeError):
    """next_move/observe/set_desired were called out of order."""


class UVSSettings(BaseModel):
    """How the servo explores, steps and stops. Errors name the bad value and the allowed range."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    target: Literal["reward", "error"] = "reward"
    """reward: r is a learned reward vector, desired = ones(d); error: r is a feature change and
    desired is the error e = f* - f given with set_desired()."""
    step_rule: Literal["transpose", "pinv"] = "transpose"
    """transpose: gradient step J^T desired (Cauchy point); pinv: the paper's J^+ desired."""
    max_step: float = Field(0.05, gt=0, le=1.0)
    """Trust region on ||dq|| of every move, in joint units (rad or m)."""
    probe: float = Field(0.02, gt=0, le=0.5)
    """Exploration amplitude p of the probes; a central probe's middle move is 2p long."""
    j0_scheme: Literal["one_sided", "central", "random"] = "one_sided"
    """J0 probes: one_sided staircase (n + 1 moves), central along the axes or a random basis (3n)."""
    j0_return: bool = True
    """one_sided: end the staircase with a move back to where it started (n + 1 moves); False: servo
    on from where it ends (n moves). The move back is only there to measure J at the start, and a
    re-probe after each bad step pays it every time."""
    seed: int = Field(0, ge=0)
    """Seed of the random probe basis."""
    gain: float = Field(1.0, gt=0, le=10.0)
    """Fraction of the linear model's full step taken (before the trust region)."""
    damping: float = Field(0.01, ge=0, le=1.0)
    """Damped least squares for pinv: lambda = damping * largest singular value of J."""
    broyden_alpha: float = Field(0.5, gt=0, le=1.0)
    """Broyden update rate; 1 is the classic secant update, less averages noise."""
    r_thres: float = Field(0.0, ge=-1.0, le=1.0)
    """A servo step whose progress is not above this is bad: undone, trust region halved."""
    max_reestimates: int = Field(3, ge=0, le=100)
    """Cap on checks and J0 re-probes after the first estimate."""
    max_steps: int = Field(100, ge=1, le=100_000)
    """Servo steps (probes and returns not counted) before stopping with max_steps."""
    patience: int = Field(15, ge=1, le=100_000)
    """Servo steps without score improvement before stopping with no_progress."""
    min_improvement: float = Field(0.0, ge=0)
    """A score must beat the best by more than this to count as improvement."""
    tolerance: float = Field(5.0, ge=0)
    """Error target: converged when every view's point error is at most this (feature units: px). Blob
    features taught from a goal image agree with the goal to a few pixels (a held object hides part of
    the target), so a tolerance under that floor is never met and the servo ends no_progress there."""
    converge_progress: float = Field(0.0, ge=-1.0, le=1.0)
    """Reward target: converged when no check probe away from the best pose scored a mean reward above this."""
    use_goal_gap: bool = True
    """Reward target: take the goal gap where the task function gives one (run_servo); False: servo on
    the probes alone, as models without a goal level do (an ablation switch)."""
    step_to_gap: bool = False
    """Reward target with goal gaps: size each step by what is left to gain, the step whose predicted
    reward J dq best matches each view's goal gap R(here -> goal) (shorter than the trust region near
    the goal), instead of always the trust region's length (R_max = ones). A fixed-length step
    overshoots the goal, and every bad step costs an undo and (refine) a re-probe."""
    goal_tolerance: float = Field(0.2, ge=0.0, le=1.0)
    """Reward target with goal gaps (set_goal_gap): converged when every view's mean R(here -> goal) is at
    most this; an optimum of the probes with a larger gap is a local_optimum, not the goal."""
    optimum_tolerance: float = Field(0.4, ge=0.0, le=1.0)
    """Reward target with goal gaps: at an optimum of the probes (a check found no better probe), converged
    when every view's gap is within this (at least ``goal_tolerance``), else an escape or local_optimum.
    The probes already say no move nearby gains, so the gap only has to say the goal level is near: a
    robot's view of the goal need not score the demos' goal level (measured 0.1-0.33 per view at the
    exact goal), while false optima far out sit on tanh's flat end."""
    backtrack: bool = False
    """refine: the first bad step in a row is undone and tried again at half its length along the same
    direction (J not corrected by it: a step past the optimum says the step was long, not that J points
    wrong); a second bad step in a row re-probes J as without. Saves the re-probe's n + 1 moves
    whenever the shorter step along the same line works."""
    gap_check: bool = False
    """Reward target with goal gaps: a gap within tolerance starts a check (central probes of the full
    amplitude, as at min_scale) instead of stopping at once; converged only when no probe improves,
    else the servo goes on with the J the probes measured (at most max_reestimates checks). A robot's
    view of the goal need not score the demos' goal level, so a gap alone can stop centimetres short."""
    min_scale: float = Field(0.125, gt=0, le=1.0)
    """The trust-region scale never falls under this: a bad step there triggers a check (reward) or a re-probe (error)."""
    grow: float = Field(2.0, ge=1.0, le=4.0)
    """The trust-region scale is multiplied by this after a good step (at most 1)."""
    refine: bool = False
    """Reward target: after a bad step J is re-probed (one-sided) at the halved scale, so it is measured
    at the scale of the next step: meant for a task function that saturates (+-1 for moves of the
    probe size), whose J from full-size probes only holds signs (measured: 9/10 vs 2/10 within 20 px)."""
    escapes: int = Field(1, ge=0, le=10)
    """Reward target with goal gaps: at a local optimum (no check probe improves while the gap says there
    is more to gain) look further out this many times before stopping: an excursion of ``escape_reach``
    out and back along each joint both ways, then on from the excursion's end of smallest goal gap
    (fresh J0 probes there) when it beats this pose's gap by ``escape_margin``."""
    escape_reach: float = Field(0.1, gt=0, le=1.0)
    """How far an escape excursion goes from the local optimum (joint units; moves of at most max_step)."""
    escape_margin: float = Field(0.05, ge=0, le=2.0)
    """An excursion's end must beat the local optimum's mean goal gap by this to be taken."""
    min_object_share: float = Field(0.0, ge=0.0, le=1.0)
    """Reward target: the reward holds while every view shows at least this share of the object's pixels
    at the goal (where the reward service can tell); a move that leaves less is ``unseen``. A block
    pushed out of a camera's crop left its model scoring a view without it, and one such model scored
    that near the goal; a block half behind a finger keeps more. 0 (the default): never checked, as
    with 0.25 trials that leave a view on their way (escape excursions, long detours) and succeed
    without the check stopped lost_view (reports/archive/taskfn11)."""
    unseen_steps: int = Field(3, ge=0, le=100)
    """Servo steps that leave a view (``unseen``), each undone like a bad step, before the servo returns
    to the best pose and stops lost_view; near the goal a step past it can sink the block behind the
    target in one view, which the next, shorter step corrects."""
    reprobe_after: int = Field(1, ge=1, le=100)
    """refine: bad steps in a row (Broyden-corrected in between) before J is re-probed at the halved scale."""
    optimum_error: float = Field(0.0, ge=0.0)
    """Error target: where the servo can gain no more (a bad step at ``min_scale``, or an error J cannot
    reduce), converged when every view's error at the best pose seen is within this (feature units),
    after moving back there; 0 (the default): never, J0 is re-probed and the run ends no_progress. For
    errors with a floor at the goal, such as a learned potential's (``--learned-signal potential``)."""
    fold_undo: bool = True
    """Error target: a bad step is not undone by a move of its own; the next step, planned from the pose
    before it (whose error the servo knows: e is additive), starts from where the robot stands, the way
    back and the step in one move, where that move is within ``max_step`` (else the way back first).
    Near the goal, where half the steps overshoot, this saves a move per bad step. False: undo, then step."""
    fold_j0: bool = False
    """Error target: a one-sided J0's way back to its start folded into the first step the same way
    (n probe moves instead of n + 1). Off by default: its n observations fit J without the least
    squares' spare one, and on a learned potential it cost success for a few moves (reports/services21)."""
    warm_cos: float = Field(0.7, ge=-1.0, le=1.0)
    """A warm-start J is trusted when its check step makes progress and cos(r, J dq) >= this."""
    return_to_best: bool = True
    """Before stopping (but converged and stopped), move back to the pose with the best score."""

    @model_validator(mode="after")
    def _probes_fit_trust_region(self) -> UVSSettings:
        if 2 * self.probe > self.max_step + 1e-12:
            raise ValueError(
                f"probe={self.probe} needs 2*probe <= max_step={self.max_step} "
                f"(a central probe's middle move is 2*probe long); allowed probe: (0, {self.max_step / 2}]"
            )
        return self


@dataclass(frozen=True)
class Move:
    """One joint-space move to execute relative to the current position."""

    dq: np.ndarray
    kind: MoveKind


def damped_pinv(J: np.ndarray, damping: float) -> np.ndarray:
    """Damped least-squares pseudo-inverse J^T (J J^T + lambda^2 I)^-1, lambda = damping * s_max."""
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    if s.size == 0 or s[0] < _ZERO_J:
        return np.zeros(J.T.shape)
    lam = damping * s[0]
    # Singular values that vanish relative to s_max carry only round-off; drop them even at damping 0.
    keep = s >= s[0] * 1e-10
    s_inv = np.zeros_like(s)
    s_inv[keep] = s[keep] / (s[keep] ** 2 + lam * lam)
    return (Vt.T * s_inv) @ U.T


def broyden_update(J: np.ndarray, dq: np.ndarray, r: np.ndarray, alpha: float) -> np.ndarray:
    """Rank-1 secant update J + alpha (r - J dq) dq^T / (dq^T dq); unchanged for a (near) zero dq."""
    n2 = float(dq @ dq)
    if n2 < _MIN_MOVE**2:
        return J
    return J + alpha * np.outer(r - J @ dq, dq) / n2


def fit_jacobian(moves: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Least squares r_k = J m_k over K moves (K x n) and observations (K x d); a direction no move
    explored gets a zero column, not NaN."""
    Jt, *_ = np.linalg.lstsq(moves, obs, rcond=None)
    return Jt.T


def one_sided_probes(basis: np.ndarray, p: float, max_step: float, back_to_start: bool = True) -> list[np.ndarray]:
    """+p along each column of ``basis`` in turn, then (``back_to_start``) back to the start in moves within ``max_step``."""
    moves = [p * u for u in basis.T]
    if not back_to_start:
        return moves
    back = -np.sum(moves, axis=0)
    n = max(1, math.ceil(float(np.linalg.norm(back)) / max_step - 1e-9))
    return moves + [back / n] * n


def central_probes(basis: np.ndarray, p: float) -> list[np.ndarray]:
    """-p, +2p, -p along each column of ``basis`` (the last move of each returns to the start)."""
    return [m for u in basis.T for m in (-p * u, 2 * p * u, -p * u)]


def _finite_vector(name: str, x: Any, size: int) -> np.ndarray:
    v = np.asarray(x, dtype=float)
    if v.shape != (size,):
        raise InvalidObservation(f"{name} must have shape ({size},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise InvalidObservation(f"{name} must be finite, got {v.tolist()}")
    return v


@dataclass
class _Plan:
    """Moves to execute before the servo decides anything, and what to do with their observations."""

    moves: deque[tuple[np.ndarray, MoveKind]]
    purpose: Literal["j0", "check", "warm", "escape", "undo", "return"]
    done: Callable[[list[np.ndarray], list[np.ndarray]], None]
    applied: list[np.ndarray]
    obs: list[np.ndarray]
    anchor_score: float | None = None
    """Reward target: the accumulated reward where the plan ends (a pose seen before), or None."""
    started: float | None = None
    gaps: list[float | None] = field(default_factory=list)
    """Reward target: the mean goal gap after each of its moves, where the caller gave one."""
    learn: bool = True
    """Its observations correct J by Broyden's rule (undo and return plans); not a backtrack's undo."""


class UVS:
    """The UVS state machine: J0 estimation, bounded steps, Broyden updates, checks, stops."""

    def __init__(
        self,
        settings: UVSSettings,
        n_joints: int,
        d: int,
        clock: Callable[[], float] = time.monotonic,
        views: int = 1,
        warm_J: Any = None,
    ) -> None:
        if not 1 <= n_joints <= 32:
            raise ValueError(f"n_joints={n_joints} is out of range 1..32")
        if not 1 <= d <= 64:
            raise ValueError(f"d={d} is out of range 1..64")
        if views < 1 or d % views:
            raise ValueError(f"views={views} must be >= 1 and divide d={d}")
        self.settings = settings
        self.n_joints = n_joints
        self.d = d
        self.views = views
        self._clock = clock
        self._rng = np.random.default_rng(settings.seed)

        self.J = np.zeros((d, n_joints))
        self.phase: Phase = "estimating"
        self._gap_checked = False
        self.step = 0
        self.stop_reason: StopReason | None = None
        self.j0_moves = 0
        """Probe moves executed (J0 estimates, warm-start check, convergence checks)."""
        self.probe_kinds: dict[str, int] = {}
        """Probe moves by what they measured: j0 (the first J0), reprobe (later J0s: refine after a bad
        step, a singular J, an escape's new start), warm (a warm start's check), check (convergence
        checks), escape (excursions from a local optimum)."""
        self._j0_plans = 0
        self.reestimates = 0
        """Checks and J0 re-probes after the first estimate."""
        self.escapes_used = 0
        """Escapes from local optima taken (``escapes``)."""
        self.j0_time_s = 0.0
        """Time (by the injected clock) spent probing, first probe to decision, all probe sets."""
        self.j0_source: Literal["probes", "warm"] = "probes"
        """Where the J the servo started from came from: fresh probes or a checked warm start."""
        self.last_reward: np.ndarray | None = None
        self.last_dq: np.ndarray | None = None
        self.last_progress: float | None = None
        self.offset = np.zeros(n_joints)
        """Sum of applied moves: the joint position relative to the start."""
        self.accumulated_reward = 0.0
        """Sum of mean(r) over all observed moves (the paper's Fig. 2C curve)."""

        self._gap: np.ndarray | None = None
        """Reward target: each view's mean R(here -> goal) at the current pose, when the caller knows it."""
        self._desired: np.ndarray | None = np.ones(d) if settings.target == "reward" else None
        self._desired_valid = True
        self._pending: Move | None = None
        self._plan: _Plan | None = None
        self._scale = 1.0
        self._stopping: StopReason | None = None
        self._best_score = 0.0 if settings.target == "reward" else -math.inf
        self._best_gap = math.inf  # the best pose's mean goal gap (reward target with gaps)
        self._best_offset = np.zeros(n_joints)
        self._best_errors: np.ndarray | None = None  # error target: each view's error at the best pose
        self._since_best = 0
        self._bad_run = 0
        self._unseen = 0  # servo steps that left a view (unseen())
        # Error target: where the last servo step was planned from (joint offset, error there), and
        # (fold_undo) a pose to go back to, folded into the next step: its offset, the feature change
        # f(there) - f(here) of the way back, known from the observations since (e is additive), and
        # what the way back is when made as a move of its own (a J0 staircase's is a probe).
        self._origin: tuple[np.ndarray, np.ndarray | None] = (np.zeros(n_joints), None)
        self._undo: tuple[np.ndarray, np.ndarray, MoveKind] | None = None
        if warm_J is not None:
            J = np.asarray(warm_J, dtype=float)
            if J.shape != (d, n_joints) or not np.all(np.isfinite(J)):
                raise InvalidObservation(f"warm-start J must be finite with shape ({d}, {n_joints}), got {J.shape}")
            self.J = J.copy()
            self._warm = True  # the check step needs the first desired vector: planned at next_move()
        else:
            self._warm = False
            self._start_j0(settings.j0_scheme)

    # ----------------------------------------------------------------------------------- public

    @property
    def error(self) -> np.ndarray | None:
        """Current error e = f* - f (error target), as given or predicted; None for the reward target."""
        return None if self.settings.target == "reward" else self._desired

    @property
    def best_offset(self) -> np.ndarray:
        """The joint offset (from the start) of the best pose seen, by the servo's own score."""
        return self._best_offset.copy()

    def set_desired(self, e: Any, valid: bool = True) -> None:
        """Error target: the current error e = f* - f (feature units), before next_move().

        ``valid=False``: f* is provisional (e.g. measured while the object hid the target), so the
        servo steps toward it but does not claim convergence."""
        if self.settings.target != "error":
            raise ProtocolError("set_desired() is for target='error'; the reward target desires ones(d)")
        if self._pending is not None:
            raise ProtocolError("set_desired() while a move awaits observe(); measure after the move")
        self._desired = _finite_vector("desired error", e, self.d)
        self._desired_valid = bool(valid)

    def set_goal_gap(self, to_goal: Any) -> None:
        """Reward target: R(here -> goal) of the start pose (d values, views stacked), before the first
        move; later poses' gaps come with their observation (``observe(dq, r, to_goal)``).

        What is left to gain from here, from a task function that knows its goal level: the servo then
        stops ``converged`` once every view's gap is within ``goal_tolerance``, scores poses by the gap
        (absolute, where the accumulated reward drifts), and calls an optimum with a larger gap a
        ``local_optimum``. Without it the servo relies on the probes alone."""
        if self.settings.target != "reward":
            raise ProtocolError("set_goal_gap() is for target='reward'")
        if self._pending is not None:
            raise ProtocolError("set_goal_gap() while a move awaits observe(); measure after the move")
        self._gap = _finite_vector("goal gap", to_goal, self.d).reshape(self.views, -1).mean(axis=1)
        if not np.any(self.offset):
            self._best_gap = float(self._gap.mean())  # the start is the first pose seen

    @property
    def goal_gap(self) -> np.ndarray | None:
        """Each view's mean R(here -> goal) as last given (set_goal_gap), or None."""
        return None if self._gap is None else self._gap.copy()

    def next_move(self) -> Move | None:
        """The next move to execute, or None once done. Call observe() after executing it."""
        if self._pending is not None:
            raise ProtocolError("next_move() called again before observe() of the previous move")
        if self.phase == "done":
            return None
        if self._warm:
            self._warm = False
            self._start_warm_check()
        if self._plan is not None:
            plan = self._plan
            if plan.started is None:
                plan.started = self._clock()
            dq, kind = plan.moves[0]
            return self._emit(dq, kind)
        return self._next_servo_move()

    def observe(self, dq_applied: Any, r: Any, to_goal: Any = None) -> None:
        """Record what the robot applied for the pending move and the observation it caused
        (``to_goal``: reward target, R(new pose -> goal) when the task function knows it)."""
        if self._pending is None:
            raise ProtocolError("observe() without a pending move; call next_move() first")
        dq = _finite_vector("applied dq", dq_applied, self.n_joints)
        r = _finite_vector("observation r", r, self.d)
        if to_goal is not None:
            if self.settings.target != "reward":
                raise ProtocolError("a goal gap is for target='reward'")
            gap = _finite_vector("goal gap", to_goal, self.d).reshape(self.views, -1).mean(axis=1)
            self._gap = gap
        move, self._pending = self._pending, None
        self.last_dq, self.last_reward = dq, r
        self.offset = self.offset + dq
        self.accumulated_reward += float(r.mean())
        e_before = self._desired if self.settings.target == "error" else None
        if e_before is not None:
            # f* fixed: e(b) = f* - f(b) = e(a) - (f(b) - f(a)); set_desired() may overwrite it.
            self._desired = e_before - r
        plan = self._plan
        if move.kind == "probe":
            self.j0_moves += 1
            if plan is not None:
                kind = "reprobe" if plan.purpose == "j0" and self._j0_plans > 1 else plan.purpose
                self.probe_kinds[kind] = self.probe_kinds.get(kind, 0) + 1
        if self._blind(move, dq, r):
            self._lose_view()
            return
        if plan is not None:
            plan.moves.popleft()
            plan.applied.append(dq)
            plan.obs.append(r)
            plan.gaps.append(None if self._gap is None else float(self._gap.mean()))
            if plan.purpose in ("undo", "return") and plan.learn:
                self._broyden(dq, r)
            if not plan.moves:
                self._plan = None
                self._end_probe_time(plan)
                if plan.anchor_score is not None and self.settings.target == "reward":
                    # Back at a pose seen before: its score is what it was, not the sum of the
                    # detour's rewards (a learned R is not exactly additive, so that sum drifts).
                    self.accumulated_reward = plan.anchor_score
                plan.done(plan.applied, plan.obs)
            return
        self._observe_step(dq, r, e_before)

    def lost_view(self, dq_applied: Any) -> None:
        """The pending move was applied but gave no observation: the object left a view (the caller's
        features vanished). The servo returns to the best pose and stops with ``lost_view``."""
        if self._pending is None:
            raise ProtocolError("lost_view() without a pending move; call next_move() first")
        dq = _finite_vector("applied dq", dq_applied, self.n_joints)
        self._pending = None
        self.offset = self.offset + dq
        self.last_dq = dq
        self._lose_view()

    def unseen(self, dq_applied: Any) -> None:
        """The pending move was applied but a view no longer shows the object, so its observation means
        nothing. A servo step is undone like a bad step (the trust region halves; under refine J is
        re-probed at that scale); a probe, or more than ``unseen_steps`` such steps in a run, returns
        to the best pose and stops ``lost_view``."""
        if self._pending is None:
            raise ProtocolError("unseen() without a pending move; call next_move() first")
        dq = _finite_vector("applied dq", dq_applied, self.n_joints)
        move, self._pending = self._pending, None
        self.offset = self.offset + dq
        self.last_dq = dq
        self._unseen += 1
        if move.kind != "step" or self._plan is not None or self._unseen > self.settings.unseen_steps:
            self._lose_view()
            return
        self.step += 1
        self._bad_run += 1
        self._set_plan([(self._origin[0] - self.offset, "return")], "undo", lambda a, o: self._after_bad(),
                       anchor_score=self.accumulated_reward)

    def stop(self, reason: StopReason = "stopped") -> None:
        """End the servo now (a stop goal); a pending move is forgotten."""
        self._pending = None
        self._finish(reason)

    def status(self) -> dict[str, Any]:
        """A JSON-friendly snapshot for the controller's status message."""
        return {
            "phase": self.phase,
            "step": self.step,
            "j0_moves": self.j0_moves,
            "j0_time_s": self.j0_time_s,
            "j0_source": self.j0_source,
            "probe_kinds": dict(self.probe_kinds),
            "reestimates": self.reestimates,
            "J": self.J.tolist(),
            "last_reward": [] if self.last_reward is None else self.last_reward.tolist(),
            "dq": [] if self.last_dq is None else self.last_dq.tolist(),
            "last_progress": self.last_progress,
            "accumulated_reward": self.accumulated_reward,
            "best_score": self._best_score,
            "goal_gap": [] if self._gap is None else self._gap.tolist(),
            "best_goal_gap": None if self._best_gap == math.inf else self._best_gap,
            "scale": self._scale,
            "stop_reason": self.stop_reason or "",
        }

    def step_direction(self, desired: np.ndarray | None = None) -> np.ndarray:
        """The unbounded step the rule gives for ``desired`` (default: the current desired vector)."""
        s = self.settings
        want = self._desired if desired is None else desired
        if want is None:
            raise ProtocolError("target='error' needs set_desired(e) before a servo step")
        if s.step_rule == "pinv":
            return s.gain * (damped_pinv(self.J, s.damping) @ want)
        g = self.J.T @ want
        Jg = self.J @ g
        denom = float(Jg @ Jg)
        if denom < _ZERO_J**2:
            return np.zeros(self.n_joints)
        return s.gain * (float(g @ g) / denom) * g

    # ---------------------------------------------------------------------------------- private

    def _emit(self, dq: np.ndarray, kind: MoveKind) -> Move:
        move = Move(dq=dq.copy(), kind=kind)
        self._pending = move
        return move

    def _set_plan(self, moves: list[tuple[np.ndarray, MoveKind]], purpose, done,
                  anchor_score: float | None = None) -> None:
        self._plan = _Plan(moves=deque(moves), purpose=purpose, done=done, applied=[], obs=[],
                           anchor_score=anchor_score)
        self.phase = "estimating" if purpose in _PROBING else "servoing"

    def _end_probe_time(self, plan: _Plan) -> None:
        if plan.purpose in _PROBING and plan.started is not None:
            self.j0_time_s += self._clock() - plan.started

    def _basis(self, scheme: str) -> np.ndarray:
        if scheme != "random":
            return np.eye(self.n_joints)
        q, rr = np.linalg.qr(self._rng.standard_normal((self.n_joints, self.n_joints)))
        return q * np.sign(np.diag(rr))

    def _start_j0(self, scheme: str, scale: float = 1.0) -> None:
        """Probe J0 where the robot stands, at the probe amplitude times ``scale`` (and step at it)."""
        p = self.settings.probe * scale
        basis = self._basis(scheme)
        back = scheme != "one_sided" or self.settings.j0_return  # central probes end where they began
        # error target: the staircase's way back is folded into the first step, like a bad step's (fold_undo)
        fold = back and scheme == "one_sided" and self.settings.target == "error" and self.settings.fold_j0
        if scheme == "one_sided":
            moves = one_sided_probes(basis, p, self.settings.max_step, back and not fold)
        else:
            moves = central_probes(basis, p)
        self._scale = scale
        self.j0_source = "probes"
        central = scheme != "one_sided"
        self._j0_plans += 1
        self._set_plan([(m, "probe") for m in moves], "j0",
                       lambda a, o: self._j0_done(a, o, central, fold),
                       # back where it began: that pose's score; ending elsewhere, the probes' rewards add up
                       anchor_score=self.accumulated_reward if back else None)

    def _j0_done(self, applied: list[np.ndarray], obs: list[np.ndarray], central: bool, fold: bool = False) -> None:
        self.J = fit_jacobian(np.array(applied), np.array(obs))
        self.phase = "servoing"
        if fold:  # the first step is planned from where the staircase began
            self._undo = (self.offset - np.sum(applied, axis=0), -np.sum(obs, axis=0), "probe")
        if central and self.settings.target == "reward" and not self._any_improves(obs):
            self._optimum()  # central probes around the start: it is an optimum already

    def _any_improves(self, obs: list[np.ndarray]) -> bool:
        """Central probes (-p, +2p, -p per direction): did any move away from the start score above
        converge_progress in any view? Away: each direction's first move and its reversed last move.
        Per view, because an optimum of the views' sum where one camera still sees a better place is
        the views disagreeing (one model's false optimum), not the goal."""
        away = []
        for i in range(0, len(obs) - 2, 3):
            away.extend([obs[i], -obs[i + 2]])
        best = max(float(o.reshape(self.views, -1).mean(axis=1).max()) for o in away)
        return best > self.settings.converge_progress

    def _start_warm_check(self) -> None:
        dq = self._bounded_step()
        if dq is None:
            self._start_j0(self.settings.j0_scheme)
            return
        self._set_plan([(dq, "probe")], "warm", self._warm_done)

    def _warm_done(self, applied: list[np.ndarray], obs: list[np.ndarray]) -> None:
        dq, r = applied[0], obs[0]
        predicted = self.J @ dq
        denom = float(np.linalg.norm(r) * np.linalg.norm(predicted))
        cos = float(r @ predicted) / denom if denom > 0 else -1.0
        e_before = None if self.settings.target == "reward" else self._desired + r
        progress = self._progress(r, e_before)
        self.last_progress = progress
        if progress > max(self.settings.r_thres, 0.0) and cos >= self.settings.warm_cos:
            self.j0_source = "warm"
            self._broyden(dq, r)
            self._update_best()
            self.phase = "servoing"
            return
        # Not trusted: undo the check move, then probe J0 afresh.
        self._set_plan([(-dq, "return")], "undo", lambda a, o: self._start_j0(self.settings.j0_scheme),
                       anchor_score=self.accumulated_reward - float(r.mean()))

    def _blind(self, move: Move, dq: np.ndarray, r: np.ndarray) -> bool:
        """Reward target: no view saw any change after a servo step of probe size. One blind view
        alone is no proof (a move along that camera's ray may change none of its pixels)."""
        if self.settings.target != "reward" or move.kind != "step":
            return False
        if float(np.linalg.norm(dq)) < 0.5 * self.settings.probe:
            return False  # small moves may be under the task function's resolution
        return float(np.abs(r).max()) < _BLIND_R

    def _lose_view(self) -> None:
        if self._plan is not None:
            self._end_probe_time(self._plan)
        self._plan = None
        self.phase = "servoing"
        self._stop_after_return("lost_view", force_return=True)

    def _progress(self, r: np.ndarray, e_before: np.ndarray | None) -> float:
        if self.settings.target == "reward":
            return float(r.mean())
        assert e_before is not None
        n0 = float(np.linalg.norm(e_before))
        if n0 <= 0:
            return 0.0
        return (n0 - float(np.linalg.norm(e_before - r))) / n0

    def _score(self) -> float:
        if self.settings.target == "reward":
            return self.accumulated_reward
        assert self._desired is not None
        return -float(np.linalg.norm(self._desired))

    def _update_best(self) -> None:
        if self._is_better():
            self._take_as_best()
        else:
            self._since_best += 1

    def _take_as_best(self) -> None:
        self._best_score = self._score()
        self._best_gap = math.inf if self._gap is None else float(self._gap.mean())
        self._best_errors = self._view_errors() if self.settings.target == "error" else None
        self._best_offset = self.offset.copy()
        self._since_best = 0

    def _is_better(self) -> bool:
        """The current pose beats the best: by the goal gap where it orders poses, else by the score."""
        eps = self.settings.min_improvement
        if self._gap is not None:
            gap = float(self._gap.mean())
            if min(gap, self._best_gap) < _GAP_SATURATED:
                return gap < self._best_gap - eps
        return self._score() > self._best_score + eps

    def _gap_sized(self) -> bool:
        # On tanh's flat end the gap no longer says how far the goal is (a few cm out it rounds to 1),
        # and J dq = 1 asks for a probe-size step: there the trust region sizes the step.
        return self.settings.step_to_gap and self._gap is not None and float(self._gap.max()) < _GAP_SATURATED

    def _view_errors(self) -> np.ndarray:
        assert self._desired is not None
        return np.linalg.norm(self._desired.reshape(self.views, -1), axis=1)

    def _bounded_step(self, error: np.ndarray | None = None) -> np.ndarray | None:
        """The next step within the trust region: for the error target toward ``error`` (default: the
        current error)."""
        sized = self._gap_sized()
        # J dq = gap: the model's own estimate of the move to its goal level; never past the trust region.
        dq = self.step_direction(np.repeat(self._gap, self.d // self.views) if sized else error)
        norm = float(np.linalg.norm(dq))
        if not np.all(np.isfinite(dq)) or norm < _MIN_MOVE:
            return None
        bound = self.settings.max_step * self._scale
        if self.settings.target == "reward" and not sized:
            # R_max = ones asks for more change than any move gives, and a learned (saturating) R's
            # J holds direction, not size: every step is the trust region long; bad steps shrink it.
            return dq * (bound / norm)
        return dq * (bound / norm) if norm > bound else dq

    def _next_servo_move(self) -> Move | None:
        s = self.settings
        if self._stopping is not None:
            self._finish(self._stopping)
            return None
        if self._gap is not None and float(self._gap.max()) <= s.goal_tolerance and not self._gap_checked:
            if s.gap_check and self.reestimates < s.max_reestimates:
                # The gap says done; the probes around here must agree. A check that finds a better
                # probe leaves its J, and the servo steps on before the gap may stop it again.
                self.reestimates += 1
                self._gap_checked = True
                self._start_check()
                return self.next_move()
            self._finish("converged")  # every view: nothing left to gain here
            return None
        if s.target == "error":
            if self._desired is None:
                raise ProtocolError("target='error' needs set_desired(e) before the first servo step")
            if self._best_score == -math.inf:
                self._best_score = self._score()  # the start is the first pose seen
                self._best_errors = self._view_errors()
            if float(self._view_errors().max()) <= s.tolerance:
                self._finish("converged" if self._desired_valid else "goal_unverified")
                return None
        if self.step >= s.max_steps:
            return self._stop_now("max_steps")
        if self._since_best >= s.patience:
            return self._stop_now("no_progress")
        if self._undo is not None:
            return self._fold_or_undo()
        dq = self._bounded_step()
        if dq is None:
            # J is (nearly) zero or blind to the desired change: fresh probes, or give up. A J that
            # moves the features but none of them toward e: the error target's optimum.
            if s.target == "error" and np.abs(self.J).max() > _ZERO_J and self._at_error_optimum():
                return self.next_move()
            if self.reestimates < s.max_reestimates:
                self.reestimates += 1
                self._start_j0(s.j0_scheme)
                return self.next_move()
            self._finish("singular_jacobian")
            return None
        if s.target == "error" and self._reachable_share() < _MIN_PREDICTED:
            if self._at_error_optimum():
                return self.next_move()
            if self.reestimates >= s.max_reestimates:
                return self._stop_now("no_progress")
            self.reestimates += 1
            self._return_to_best_then(lambda: self._start_j0(s.j0_scheme))
            return self.next_move()
        self._origin = (self.offset.copy(), self._desired.copy() if s.target == "error" else None)
        return self._emit(dq, "step")

    def _fold_or_undo(self) -> Move | None:
        """fold_undo: the step from the pose a bad step left, taken from where the robot stands (one
        move), when it is within max_step and the linear model can gain there; else the way back as a
        move of its own, and the servo decides from there as without folding."""
        back_to, r_back, kind = self._undo
        self._undo = None
        back = back_to - self.offset
        e_back = self._desired - r_back  # e = f* - f
        self._broyden(back, r_back)  # what the way back would tell Broyden is known without making it
        dq = self._bounded_step(e_back)
        if (dq is not None and self._reachable_share(e_back) >= _MIN_PREDICTED
                and float(np.linalg.norm(back + dq)) <= self.settings.max_step + 1e-12):
            self._origin = (back_to, e_back)
            return self._emit(back + dq, "step")
        # a staircase's way back is still probing (its robot time is J0 time), a bad step's an undo
        self._set_plan([(back, kind)], "j0" if kind == "probe" else "undo", lambda a, o: self._resume())
        self._plan.learn = False  # J has its lesson already
        return self.next_move()

    def _resume(self) -> None:
        self.phase = "servoing"

    def _reachable_share(self, error: np.ndarray | None = None) -> float:
        """Error target: the share of ||e|| (default: the current error) that the best move of the
        linear model (the least-squares step J^+ e, whatever the step rule) removes; near 0 when e lies
        outside what J can change."""
        e = self._desired if error is None else error
        assert e is not None
        n0 = float(np.linalg.norm(e))
        if n0 <= 0:
            return 1.0
        return 1.0 - float(np.linalg.norm(e - self.J @ (damped_pinv(self.J, self.settings.damping) @ e))) / n0

    def _observe_step(self, dq: np.ndarray, r: np.ndarray, e_before: np.ndarray | None) -> None:
        s = self.settings
        self.step += 1
        self._gap_checked = False
        origin, e_origin = self._origin
        # Against the error where the step was planned from (a folded step left from another pose).
        progress = self._progress(r, e_before) if e_origin is None else self._progress(e_origin - self._desired, e_origin)
        self.last_progress = progress
        backtrack = self._refining() and s.backtrack and progress <= s.r_thres and self._bad_run == 0
        if not backtrack:
            self._broyden(dq, r)  # a bad step tells where J is wrong too
        self._update_best()
        if progress > s.r_thres:
            self._bad_run = 0
            self._scale = min(1.0, s.grow * self._scale)
            return
        self._bad_run += 1
        if s.target == "error" and s.fold_undo and self._can_halve():
            self._scale /= 2  # go on with half the trust region, from the pose before (_fold_or_undo)
            self._undo = (origin, self._desired - e_origin, "return")
            return
        # A bad step: undo it, then go on with half the trust region, or check once it is too small.
        self._set_plan([(origin - self.offset, "return")], "undo", lambda a, o: self._after_bad(),
                       anchor_score=self.accumulated_reward - float(r.mean()))
        self._plan.learn = not backtrack  # the way back along the same line: J stays as it was

    def _can_halve(self) -> bool:
        """The trust region can halve once more without falling under min_scale."""
        return self._scale / 2 >= self.settings.min_scale - 1e-12

    def _after_bad(self) -> None:
        s = self.settings
        if self._can_halve():
            self._scale /= 2
            if self._refining() and self._bad_run >= max(s.reprobe_after, 2 if s.backtrack else 1):
                # A saturating reward's J holds signs at the scale it was probed: re-measure it at
                # the scale of the next step (one-sided: n + 1 moves).
                self._start_j0(s.j0_scheme, self._scale)
            return
        if s.target == "error" and self._at_error_optimum():
            return
        if self.reestimates >= s.max_reestimates:
            self._stop_after_return("no_progress")
            return
        self.reestimates += 1
        if s.target == "reward":
            self._return_to_best_then(self._start_check)
        else:
            self._return_to_best_then(lambda: self._start_j0(s.j0_scheme))

    def _at_error_optimum(self) -> bool:
        """Error target, nothing more to gain here: stop converged at the best pose when its error is
        within optimum_error in every view (and the desired features are valid); False otherwise."""
        s = self.settings
        if s.optimum_error <= 0 or not self._desired_valid or self._best_errors is None:
            return False
        if float(self._best_errors.max()) > s.optimum_error:
            return False
        self._stop_after_return("converged", force_return=True)
        return True

    def _refining(self) -> bool:
        return self.settings.refine and self.settings.target == "reward"

    def _start_check(self) -> None:
        s = self.settings
        p = s.probe
        self._set_plan([(m, "probe") for m in central_probes(self._basis(s.j0_scheme), p)], "check", self._check_done,
                       anchor_score=self.accumulated_reward)

    def _check_done(self, applied: list[np.ndarray], obs: list[np.ndarray]) -> None:
        self.phase = "servoing"
        if not self._any_improves(obs):
            self._optimum()
            return
        # The check shows J was wrong at this scale: take the J it measured and go on from here.
        self.J = fit_jacobian(np.array(applied), np.array(obs))

    def _optimum(self) -> None:
        """No probe improves on this pose: the goal, unless the goal gap says there is more to gain
        (then an escape while any is left, else a local optimum)."""
        s = self.settings
        if self._gap is not None and float(self._gap.max()) > max(s.optimum_tolerance, s.goal_tolerance):
            if self.escapes_used < s.escapes:
                self.escapes_used += 1
                self._start_escape()
            else:
                self._stop_after_return("local_optimum")
        else:
            self._finish("converged")

    def _start_escape(self) -> None:
        """Out and back along each joint both ways, ``escape_reach`` far (probe moves, in legs of at
        most max_step): the goal gap at each excursion's end says where the optimum is not local."""
        s = self.settings
        legs = math.ceil(s.escape_reach / s.max_step - 1e-9)
        leg = s.escape_reach / legs
        moves: list[tuple[np.ndarray, MoveKind]] = []
        for axis in np.eye(self.n_joints):
            for sign in (1.0, -1.0):
                moves += [(sign * leg * axis, "probe")] * legs + [(-sign * leg * axis, "probe")] * legs
        assert self._gap is not None
        origin_gap = float(self._gap.mean())
        self._set_plan(moves, "escape", lambda a, o: None, anchor_score=self.accumulated_reward)
        plan = self._plan  # its gaps, recorded move by move, decide where to go on
        plan.done = lambda a, o: self._escape_done(plan, legs, origin_gap)

    def _escape_done(self, plan: _Plan, legs: int, origin_gap: float) -> None:
        """Go on from the excursion end of smallest gap if it beats the origin's, else stop there."""
        ends = [(k * 2 * legs + legs - 1) for k in range(2 * self.n_joints)]
        scored = [(plan.gaps[i], i) for i in ends if plan.gaps[i] is not None]
        best_gap, i = min(scored) if scored else (math.inf, -1)
        if best_gap > origin_gap - self.settings.escape_margin:
            self._stop_after_return("local_optimum")
            return
        there = np.sum(plan.applied[i - legs + 1:i + 1], axis=0)  # as applied (the robot may have clamped)

        def arrived(a: list[np.ndarray], o: list[np.ndarray]) -> None:
            # The new start: best by the gap (the servo's evidence), with a J measured here.
            self._take_as_best()
            self._bad_run = 0
            self._start_j0(self.settings.j0_scheme)
        self._set_plan([(there / legs, "step")] * legs, "return", arrived)

    def _broyden(self, dq: np.ndarray, r: np.ndarray) -> None:
        self.J = broyden_update(self.J, dq, r, self.settings.broyden_alpha)

    def _return_moves(self) -> list[tuple[np.ndarray, MoveKind]]:
        back = self._best_offset - self.offset
        dist = float(np.linalg.norm(back))
        if dist <= _AT_POSE * self.settings.max_step:
            return []  # there already, up to what the robot applies (it settles within a tolerance)
        n = math.ceil(dist / self.settings.max_step - 1e-9)
        return [(back / n, "return")] * n

    def _return_to_best_then(self, then: Callable[[], None]) -> None:
        moves = self._return_moves()
        if not moves:
            then()
            return
        self._set_plan(moves, "return", lambda a, o: then(), anchor_score=self._best_score)

    def _stop_after_return(self, reason: StopReason, force_return: bool = False) -> None:
        """Stop at the next move: back to the best pose first (with return_to_best)."""
        self._stopping = reason
        self._undo = None
        if self.settings.return_to_best or force_return:
            moves = self._return_moves()
            if moves:
                self._set_plan(moves, "return", lambda a, o: None, anchor_score=self._best_score)

    def _stop_now(self, reason: StopReason) -> Move | None:
        self._stop_after_return(reason)
        return self.next_move()

    def _finish(self, reason: StopReason) -> None:
        self.phase = "done"
        self.stop_reason = reason
        self._plan = None


@dataclass
class LoopTrace:
    """What closed_loop() saw: joint positions after each move, the moves and their kinds."""

    q: list[np.ndarray]
    moves: list[Move]
    observations: list[np.ndarray]


def closed_loop(
    uvs: UVS,
    q0: np.ndarray,
    observe: Callable[[np.ndarray, np.ndarray], np.ndarray],
    error: Callable[[np.ndarray], np.ndarray] | None = None,
    clamp: Callable[[np.ndarray], np.ndarray] | None = None,
    max_moves: int = 10_000,
    to_goal: Callable[[np.ndarray], np.ndarray] | None = None,
) -> LoopTrace:
    """Drive ``uvs`` against an in-process plant until done (tests, offline experiments).

    ``observe(q_a, q_b)`` returns the observation r of moving from q_a to q_b; ``error(q)`` the
    error e = f* - f(q) for the error target (given with set_desired() before every move);
    ``clamp(q)`` the position the robot really reaches (joint limits); ``to_goal(q)`` the goal
    gap R(q -> goal) of the reward target (set_goal_gap, then with every observation).
    """
    q = np.asarray(q0, dtype=float).copy()
    trace = LoopTrace(q=[q.copy()], moves=[], observations=[])
    if to_goal is not None:
        uvs.set_goal_gap(to_goal(q))
    for _ in range(max_moves):
        if error is not None and uvs.phase != "done":
            uvs.set_desired(error(q))
        move = uvs.next_move()
        if move is None:
            break
        q_b = q + move.dq
        if clamp is not None:
            q_b = clamp(q_b)
        r = observe(q, q_b)
        uvs.observe(q_b - q, r, None if to_goal is None else to_goal(q_b))
        q = q_b
        trace.q.append(q.copy())
        trace.moves.append(move)
        trace.observations.append(np.asarray(r, dtype=float))
    return trace
