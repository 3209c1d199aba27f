"""Uncalibrated visual servoing (UVS) as a pure state machine: no bus, no clock of its own.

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

Phases: ``estimating`` (J0 from exploratory probe moves), ``servoing`` (steps + Broyden updates),
``done`` (``stop_reason`` says why; ``next_move()`` returns None).

J0 scheme: along each of n orthonormal directions u (the joint axes for ``"central"``, a seeded
random orthonormal basis for ``"random"``) the robot moves -p u, +2p u, -p u (the last one returns to
the start, kind ``"return"``), 3n moves in all. J0 is the least-squares fit of r = J dq over all of
them; for a noise-free plant this equals the central difference (g(q+pu) - g(q-pu)) / 2p, and noise
averages over three observations. The first and the reversed last move are the two one-sided
moves away from the start, so the same probes tell whether any direction improves at all.

Servo step (bounded by the trust region ``max_step`` on ||dq||, times the line-search scale):

- ``"pinv"``: dq = gain * J^+ desired with a damped pseudo-inverse (damped least squares, damping
  relative to the largest singular value, so a singular or tiny J gives no giant step).
- ``"transpose"``: dq = gain * t * J^T desired with t = ||g||^2 / ||J g||^2, g = J^T desired: the
  exact minimiser of ||desired - J dq|| along the gradient (the Cauchy point), so the gain has the
  same meaning as for pinv and J's units (reward/rad, px/rad) do not matter.

A learned task function trains only the mean of its vector, so J is nearly rank 1 and pinv follows
its noisy smallest singular direction; the gradient step does not (see DESIGN.md, "the step rule"),
which is why ``transpose`` is the default.

After every servo step the Broyden rank-1 update J += alpha (r - J dq) dq^T / (dq^T dq) runs.
A step's *progress* is mean(r) (reward target) or the relative error reduction
(||e|| - ||e - r||) / ||e|| (error target). Progress under ``r_thres`` for ``bad_steps`` steps in a
row re-estimates J0 where the robot stands (at most ``max_reestimates`` times; after that the servo
goes on with Broyden alone until another stopping rule ends it). With ``line_search`` a bad step is
first undone (a ``"return"`` move) and retried with half the trust region; the scale grows back
after a good step; J0 is re-estimated only once the scale fell under ``min_scale``.

A *blind* step (reward target, every component of r under 1e-3: the task function saw no change,
e.g. the object left every view) is bad whatever ``r_thres`` says, is undone at once, and feeds no
Broyden update; with refine the probes then run back where the object was seen. Without this a
servo keeps stepping the same way on zero rewards (measured: 50 cm out of view).

Stopping rules, checked in this order:

- ``converged``: reward target: after a J0 estimate no probe move away from the start scored a
  mean reward above ``converge_progress`` (an optimum of the task function at the probe scale);
  error target: ||e|| <= ``tolerance`` (the probe rule is not used there: an error has an absolute
  zero, and a local minimum of ||e|| is no success, it ends by ``no_progress``).
- ``singular_jacobian``: J (nearly) zero, or it maps the desired change to no motion, and no
  re-estimate is left.
- ``max_steps``: ``max_steps`` servo steps taken.
- ``no_progress``: ``patience`` servo steps without the score improving by more than
  ``min_improvement`` (score: accumulated mean reward for the reward target, -||e|| for the error
  target).
- ``stopped``: the caller called ``stop()``.

With ``return_to_best`` a ``max_steps`` or ``no_progress`` stop first moves back (``"return"``
moves, each within the trust region) to the joint offset where the score was best, because an
oscillating or drifting servo otherwise ends wherever the last step left it.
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
StopReason = Literal["converged", "singular_jacobian", "max_steps", "no_progress", "stopped"]

# Applied moves shorter than this carry no direction information (e.g. a joint at its limit).
_MIN_MOVE = 1e-9
# A servo step whose reward components are all under this saw no change at all: the task
# function went blind (the object left every view, or an object-centred input hides it).
_BLIND_R = 1e-3
# A Jacobian whose largest singular value is under this is treated as zero.
_ZERO_J = 1e-12


class UVSError(Exception):
    """Base class of the errors raised by the UVS state machine."""


class InvalidObservation(UVSError, ValueError):
    """An observation, applied move or desired vector is NaN/inf or has the wrong shape."""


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
    """Exploration amplitude p of the J0 probes; the middle probe move is 2p long."""
    j0_scheme: Literal["central", "random"] = "central"
    """Probe directions: joint axes or a seeded random orthonormal basis."""
    seed: int = Field(0, ge=0)
    """Seed of the random probe basis."""
    gain: float = Field(1.0, gt=0, le=10.0)
    """Fraction of the linear model's full step taken (before the trust region)."""
    damping: float = Field(0.01, ge=0, le=1.0)
    """Damped least squares for pinv: lambda = damping * largest singular value of J."""
    broyden_alpha: float = Field(0.5, gt=0, le=1.0)
    """Broyden update rate; 1 is the classic secant update, less averages noise."""
    r_thres: float = Field(0.0, ge=-1.0, le=1.0)
    """A servo step whose progress is under this is bad (re-estimate or halve)."""
    bad_steps: int = Field(1, ge=1, le=100)
    """Bad steps in a row before J0 is re-estimated."""
    max_reestimates: int = Field(3, ge=0, le=100)
    """Cap on J0 re-estimates after the first estimate."""
    max_steps: int = Field(100, ge=1, le=100_000)
    """Servo steps (probes not counted) before stopping with max_steps."""
    patience: int = Field(15, ge=1, le=100_000)
    """Servo steps without score improvement before stopping with no_progress."""
    min_improvement: float = Field(0.0, ge=0)
    """A score must beat the best by more than this to count as improvement."""
    tolerance: float = Field(2.0, ge=0)
    """Error target: converged when ||e|| <= tolerance (feature units, e.g. px)."""
    converge_progress: float = Field(0.0, ge=-1.0, le=1.0)
    """Reward target: converged when no probe move away from the start scored a mean reward above this."""
    line_search: bool = False
    """Undo a bad step and retry with half the trust region before re-estimating J0."""
    min_scale: float = Field(0.125, gt=0, le=1.0)
    """Line search: re-estimate J0 once the trust-region scale falls under this. Refine: converged
    once the scale would fall under this."""
    grow: float = Field(2.0, ge=1.0, le=4.0)
    """Line search and refine: the trust-region scale is multiplied by this after a good step (at most 1)."""
    refine: bool = False
    """Reward target: a bad step (or probes of which none improves) halves the trust region and
    re-estimates J0 where the robot stands with probes scaled alike, so J is measured at the scale
    of the next step; a good step doubles the scale back (at most 1). Converged once the scale
    would fall under min_scale: an optimum of the task function to that resolution. Meant for a
    task function that saturates (+-1 for moves of the probe size), whose J from full-size probes
    only holds signs, and whose optimum a fixed trust region keeps stepping across. Refinement
    re-estimates are not counted against max_reestimates (min_scale bounds them)."""
    return_to_best: bool = True
    """On max_steps/no_progress, move back to the joint offset with the best score."""

    @model_validator(mode="after")
    def _probes_fit_trust_region(self) -> UVSSettings:
        if 2 * self.probe > self.max_step + 1e-12:
            raise ValueError(
                f"probe={self.probe} needs 2*probe <= max_step={self.max_step} "
                f"(the middle probe move is 2*probe long); allowed probe: (0, {self.max_step / 2}]"
            )
        return self


@dataclass(frozen=True)
class Move:
    """One joint-space move to execute relative to the current position."""

    dq: np.ndarray
    kind: MoveKind


@dataclass
class _Probe:
    """Book-keeping of one J0 estimate in progress."""

    planned: deque[tuple[np.ndarray, MoveKind]]
    moves: list[np.ndarray] = field(default_factory=list)
    obs: list[np.ndarray] = field(default_factory=list)
    started: float | None = None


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


def _finite_vector(name: str, x: Any, size: int) -> np.ndarray:
    v = np.asarray(x, dtype=float)
    if v.shape != (size,):
        raise InvalidObservation(f"{name} must have shape ({size},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise InvalidObservation(f"{name} must be finite, got {v.tolist()}")
    return v


class UVS:
    """The UVS state machine: J0 estimation, bounded steps, Broyden updates, re-estimates, stops."""

    def __init__(
        self,
        settings: UVSSettings,
        n_joints: int,
        d: int,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 1 <= n_joints <= 32:
            raise ValueError(f"n_joints={n_joints} is out of range 1..32")
        if not 1 <= d <= 64:
            raise ValueError(f"d={d} is out of range 1..64")
        self.settings = settings
        self.n_joints = n_joints
        self.d = d
        self._clock = clock
        self._rng = np.random.default_rng(settings.seed)

        self.J = np.zeros((d, n_joints))
        self.phase: Phase = "estimating"
        self.step = 0
        self.stop_reason: StopReason | None = None
        self.j0_moves = 0
        """Probe moves executed for all J0 estimates together."""
        self.reestimates = 0
        self.j0_time_s = 0.0
        """Time (by the injected clock) spent in J0 estimates, first probe to J0, all estimates."""
        self.last_reward: np.ndarray | None = None
        self.last_dq: np.ndarray | None = None
        self.last_progress: float | None = None
        self.offset = np.zeros(n_joints)
        """Sum of applied moves: the joint position relative to the start."""
        self.accumulated_reward = 0.0
        """Sum of mean(r) over all observed moves (the paper's Fig. 2C curve)."""

        self._desired: np.ndarray | None = np.ones(d) if settings.target == "reward" else None
        self._pending: Move | None = None
        self._pending_error: np.ndarray | None = None
        self._probe: _Probe | None = None
        self._bad_run = 0
        self._scale = 1.0
        self._undo: np.ndarray | None = None
        self._after_undo: Literal["estimate", "converged"] | None = None
        self._returns: deque[np.ndarray] = deque()
        self._stopping: StopReason | None = None
        self._best_score = -math.inf
        self._best_offset = np.zeros(n_joints)
        self._since_best = 0
        self._start_estimate()

    # ----------------------------------------------------------------------------------- public

    @property
    def error(self) -> np.ndarray | None:
        """Current error e = f* - f (error target), as given or predicted; None for the reward target."""
        return None if self.settings.target == "reward" else self._desired

    def set_desired(self, e: Any) -> None:
        """Error target: the current error e = f* - f (feature units), before next_move()."""
        if self.settings.target != "error":
            raise ProtocolError("set_desired() is for target='error'; the reward target desires ones(d)")
        if self._pending is not None:
            raise ProtocolError("set_desired() while a move awaits observe(); measure after the move")
        self._desired = _finite_vector("desired error", e, self.d)

    def next_move(self) -> Move | None:
        """The next move to execute, or None once done. Call observe() after executing it."""
        if self._pending is not None:
            raise ProtocolError("next_move() called again before observe() of the previous move")
        if self.phase == "done":
            return None
        if self.phase == "estimating":
            assert self._probe is not None
            if self._probe.started is None:
                self._probe.started = self._clock()
            dq, kind = self._probe.planned[0]
            return self._emit(dq, kind)
        return self._next_servo_move()

    def observe(self, dq_applied: Any, r: Any) -> None:
        """Record what the robot applied for the pending move and the observation it caused."""
        if self._pending is None:
            raise ProtocolError("observe() without a pending move; call next_move() first")
        dq = _finite_vector("applied dq", dq_applied, self.n_joints)
        r = _finite_vector("observation r", r, self.d)
        move, self._pending = self._pending, None
        self.last_dq, self.last_reward = dq, r
        self.offset = self.offset + dq
        self.accumulated_reward += float(r.mean())
        e_before = self._desired if self.settings.target == "error" else None
        if e_before is not None:
            # f* fixed: e(b) = f* - f(b) = e(a) - (f(b) - f(a)); set_desired() may overwrite it.
            self._desired = e_before - r
        if self.phase == "estimating":
            self._observe_probe(dq, r)
        else:
            self._observe_servo(move, dq, r, e_before)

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
            "reestimates": self.reestimates,
            "J": self.J.tolist(),
            "last_reward": [] if self.last_reward is None else self.last_reward.tolist(),
            "dq": [] if self.last_dq is None else self.last_dq.tolist(),
            "last_progress": self.last_progress,
            "accumulated_reward": self.accumulated_reward,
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

    def _start_estimate(self) -> None:
        refine = self._refining()
        p = self.settings.probe * (self._scale if refine else 1.0)
        if self.settings.j0_scheme == "central":
            basis = np.eye(self.n_joints)
        else:
            q, rr = np.linalg.qr(self._rng.standard_normal((self.n_joints, self.n_joints)))
            basis = q * np.sign(np.diag(rr))
        planned: deque[tuple[np.ndarray, MoveKind]] = deque()
        for u in basis.T:
            planned.extend([(-p * u, "probe"), (2 * p * u, "probe"), (-p * u, "return")])
        self._probe = _Probe(planned=planned)
        self.phase = "estimating"
        self._bad_run = 0
        if not refine:
            self._scale = 1.0
        self._undo = None

    def _observe_probe(self, dq: np.ndarray, r: np.ndarray) -> None:
        probe = self._probe
        assert probe is not None
        probe.planned.popleft()
        probe.moves.append(dq)
        probe.obs.append(r)
        self.j0_moves += 1
        if probe.planned:
            return
        M = np.array(probe.moves)  # K x n
        R = np.array(probe.obs)  # K x d
        # Least squares r_k = J m_k; a direction the robot could not move in gets a zero column.
        Jt, *_ = np.linalg.lstsq(M, R, rcond=None)
        self.J = Jt.T
        assert probe.started is not None
        self.j0_time_s += self._clock() - probe.started
        self._probe = None
        self.phase = "servoing"
        if self.settings.target == "reward":
            # Moves away from the start: each direction's first move and its reversed last move.
            away = []
            for i in range(0, len(probe.obs), 3):
                away.extend([probe.obs[i], -probe.obs[i + 2]])
            if max(float(o.mean()) for o in away) <= self.settings.converge_progress:
                if self._refining() and self._scale / 2 >= self.settings.min_scale:
                    self._scale /= 2  # nothing better at this scale: look closer
                    self._start_estimate()
                else:
                    self._finish("converged")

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

    def _next_servo_move(self) -> Move | None:
        s = self.settings
        if self._returns:
            return self._emit(self._returns[0], "return")
        if self._stopping is not None:
            self._finish(self._stopping)
            return None
        if self._undo is not None:
            return self._emit(self._undo, "return")
        if s.target == "error":
            if self._desired is None:
                raise ProtocolError("target='error' needs set_desired(e) before the first servo step")
            if float(np.linalg.norm(self._desired)) <= s.tolerance:
                self._finish("converged")
                return None
        if self.step >= s.max_steps:
            return self._begin_stop("max_steps")
        if self._since_best >= s.patience:
            return self._begin_stop("no_progress")
        dq = self.step_direction()
        norm = float(np.linalg.norm(dq))
        if not np.all(np.isfinite(dq)) or norm < _MIN_MOVE:
            # J is (nearly) zero or blind to the desired change: fresh probes, or give up.
            if self.reestimates < s.max_reestimates:
                self.reestimates += 1
                self._start_estimate()
                return self.next_move()
            self._finish("singular_jacobian")
            return None
        bound = s.max_step * self._scale
        if norm > bound:
            dq = dq * (bound / norm)
        return self._emit(dq, "step")

    def _observe_servo(self, move: Move, dq: np.ndarray, r: np.ndarray, e_before: np.ndarray | None) -> None:
        s = self.settings
        blind = s.target == "reward" and move.kind == "step" and float(np.max(np.abs(r))) < _BLIND_R
        if not blind:  # a blind step says nothing about J
            self._broyden(dq, r)
        if move.kind == "return":
            if self._returns:
                self._returns.popleft()
            else:
                self._undo = None
                after, self._after_undo = self._after_undo, None
                if after == "estimate":
                    self._start_estimate()
                elif after == "converged":
                    self._stopping_now("converged")
            return
        self.step += 1
        progress = self._progress(r, e_before)
        self.last_progress = progress
        score = self._score()
        if score > self._best_score + s.min_improvement:
            self._best_score = score
            self._best_offset = self.offset.copy()
            self._since_best = 0
        else:
            self._since_best += 1
        if progress >= s.r_thres and not blind:
            self._bad_run = 0
            self._scale = min(1.0, s.grow * self._scale)
            return
        self._bad_run += 1
        if blind:
            # Never go on without a signal: step back to where the task function saw the object,
            # and only then probe (refine) or stop.
            self._undo = -dq
        if self._refining():
            if self._scale / 2 < s.min_scale:
                if blind:
                    self._after_undo = "converged"
                else:
                    self._stopping_now("converged")
                return
            self._scale /= 2
            if blind:
                self._after_undo = "estimate"
            else:
                self._start_estimate()
            return
        if blind:
            return
        if s.line_search and self._scale / 2 >= s.min_scale:
            self._scale /= 2
            self._undo = -dq
            self._bad_run = 0
            return
        if self._bad_run >= s.bad_steps and self.reestimates < s.max_reestimates:
            self.reestimates += 1
            self._start_estimate()

    def _refining(self) -> bool:
        return self.settings.refine and self.settings.target == "reward"

    def _stopping_now(self, reason: StopReason) -> None:
        """Stop at the next move: back to the best offset first (with return_to_best)."""
        self._stopping = reason
        if self.settings.return_to_best:
            self._plan_return()

    def _broyden(self, dq: np.ndarray, r: np.ndarray) -> None:
        self.J = broyden_update(self.J, dq, r, self.settings.broyden_alpha)

    def _begin_stop(self, reason: StopReason) -> Move | None:
        self._stopping_now(reason)
        return self._next_servo_move()

    def _plan_return(self) -> None:
        back = self._best_offset - self.offset
        dist = float(np.linalg.norm(back))
        if dist > _MIN_MOVE:
            n = math.ceil(dist / self.settings.max_step - 1e-9)
            self._returns.extend(back / n for _ in range(n))

    def _finish(self, reason: StopReason) -> None:
        self.phase = "done"
        self.stop_reason = reason
        self._returns.clear()
        self._probe = None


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
) -> LoopTrace:
    """Drive ``uvs`` against an in-process plant until done (tests, offline experiments).

    ``observe(q_a, q_b)`` returns the observation r of moving from q_a to q_b; ``error(q)`` the
    error e = f* - f(q) for the error target (given with set_desired() before every move);
    ``clamp(q)`` the position the robot really reaches (joint limits).
    """
    q = np.asarray(q0, dtype=float).copy()
    trace = LoopTrace(q=[q.copy()], moves=[], observations=[])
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
        uvs.observe(q_b - q, r)
        q = q_b
        trace.q.append(q.copy())
        trace.moves.append(move)
        trace.observations.append(np.asarray(r, dtype=float))
    return trace
