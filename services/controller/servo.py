"""One servo run: the exact step protocol (docs/architecture.md), over any rig (bus, or in-process).

The step: note frames a (shown after the last settle), command, wait until the robot reports
the command settled, take the first frames showing that settled state (b), observe r(a -> b),
feed the UVS. The same code drives the Zenoh rig (services/controller/node.py) and the
in-process rig used for fast research, so what is measured is what ships.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from schemas.messages import ServoSummary
from schemas.tasks import SUCCESS_PX
from services.controller.features import FeatureError
from services.controller.uvs import UVS, UVSSettings

log = logging.getLogger("eyehand.controller")

# The success rule (schemas.tasks) is used only to report the robot time to success from the
# ground truth a simulated rig provides, never for control.
REPORT_SUCCESS_PX = SUCCESS_PX


class ServoError(RuntimeError):
    """The servo cannot go on (robot gone, reward service failing, no frames)."""


class RobotLost(ServoError):
    """The robot disappeared (liveliness token gone) during the run."""


@dataclass(frozen=True)
class RobotDesc:
    """What the controller needs of a robot (from robot/<id>/info)."""

    robot: str
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    max_step: np.ndarray
    task_joints: tuple[str, ...]

    @property
    def task_index(self) -> np.ndarray:
        names = self.task_joints or self.joint_names
        return np.array([self.joint_names.index(n) for n in names])


@dataclass
class Capture:
    """Frames (one per camera) showing one settled state."""

    seqs: list[int]
    images: list[np.ndarray] | None = None


@dataclass
class Settled:
    q: np.ndarray
    settle_s: float  # robot time the motion took


@dataclass
class Truth:
    pixel_error: float
    error_3d_m: float


class Rig(Protocol):
    def robot(self) -> RobotDesc: ...
    def q(self) -> np.ndarray: ...
    def move(self, q_target: np.ndarray) -> Settled: ...
    def capture(self, with_images: bool) -> Capture: ...
    def reward(self, a: Capture, b: Capture) -> np.ndarray: ...
    def truth(self) -> Truth | None: ...
    # last_to_goal: np.ndarray | None, R(b -> goal) of the last reward() call where the models know it
    # last_object_share: dict camera -> share of the object's goal pixels frame b shows (None: unknown)


class TaskFunction(Protocol):
    target: str  # "reward" or "error"
    needs_images: bool

    def start(self, rig: Rig, first: Capture) -> int: ...  # -> d
    def observe(self, rig: Rig, a: Capture, b: Capture) -> np.ndarray: ...
    def desired(self, b: Capture) -> np.ndarray | None: ...
    # to_goal(rig) -> np.ndarray | None: optional (the learned reward), R(b -> goal) of the last observe


class OutOfView(Exception):
    """A camera's task-function input no longer shows the object: its reward there means nothing."""


def check_in_view(rig: Rig, min_share: float) -> None:
    """Raise OutOfView when a view of the last reward showed under `min_share` of the object's goal
    pixels (rigs that cannot tell, or models that do not know their object, pass)."""
    shares = getattr(rig, "last_object_share", None) or {}
    low = {cam: v for cam, v in shares.items() if v is not None and v < min_share}
    if low:
        raise OutOfView(", ".join(f"camera {c} shows {100 * v:.0f}% of the object (under {100 * min_share:.0f}%)"
                                  for c, v in low.items()))


class LearnedTaskFunction:
    """The learned reward: r = R(a -> b) from the reward service."""

    target = "reward"
    needs_images = False

    def start(self, rig: Rig, first: Capture) -> int:
        # R(a -> a) must be zero (T(0) = 0): also tells d.
        r0 = rig.reward(first, first)
        if np.max(np.abs(r0)) > 0.05:
            log.warning("task function gives %s for no change; UVS assumes R(0) = 0", np.round(r0, 3))
        return len(r0)

    def observe(self, rig: Rig, a: Capture, b: Capture) -> np.ndarray:
        return rig.reward(a, b)

    def desired(self, b: Capture) -> np.ndarray | None:
        return None

    @staticmethod
    def to_goal(rig: Rig) -> np.ndarray | None:
        """R(b -> goal) that came with the last reward (None: the models have no goal level)."""
        return getattr(rig, "last_to_goal", None)


class LearnedPotentialTaskFunction:
    """The learned task function as an error to drive to zero: each view's goal level - potential(b)
    (the reward service's ``level_gap``, R(b -> goal) before its tanh) is the error e, its change
    between two frames the feature change. The reward R(a -> b) = tanh(p(b) - p(a)) saturates for moves
    of a few centimetres, so a J probed from it holds only signs and the servo re-probed it after every
    bad step; the potential does not saturate, so one J0 and Broyden's updates carry the run.

    ``tolerance``: converged when every view's error norm is within it; ``optimum_error``: where no
    step gains any more, converged when the best pose's is within it (UVSSettings.optimum_error): at
    the goal a view's error keeps a floor, since the robot's view of the goal need not score the
    demos' goal level."""

    target = "error"
    needs_images = False
    goal_valid = True

    def __init__(self, tolerance: float, optimum_error: float) -> None:
        # the Gauss-Newton step J^+ e: sized by the error itself, so steps shorten near the goal (the
        # gradient step J^T e of the same error stopped short more often: reports/archive/services17)
        self.uvs_overrides = {"tolerance": tolerance, "optimum_error": optimum_error, "step_rule": "pinv"}
        self._error: dict[tuple[int, ...], np.ndarray] = {}
        self.start_norm: float | None = None
        self.best_norm = float("inf")
        """The error's norm at the start and the least seen: how much of the way the run made."""

    def note(self, rig: Rig, a: Capture, b: Capture) -> None:
        """Keep b's error from the reward reply just received for R(a -> b) (rig.last_level_gap)."""
        level = getattr(rig, "last_level_gap", None)
        if level is None:
            raise ServoError("--learned-signal potential needs task functions with a goal level and state input "
                             "(the reward service sent no level_gap): retrain them with eyehand train, or servo on "
                             "the reward")
        self._error = {k: v for k, v in self._error.items() if k == tuple(a.seqs)}  # a's is the one still needed
        e = self._error[tuple(b.seqs)] = np.asarray(level, float)
        norm = float(np.linalg.norm(e))
        self.start_norm = norm if self.start_norm is None else self.start_norm
        self.best_norm = min(self.best_norm, norm)

    def start(self, rig: Rig, first: Capture) -> int:
        rig.reward(first, first)
        self.note(rig, first, first)
        return len(self._error[tuple(first.seqs)])

    def observe(self, rig: Rig, a: Capture, b: Capture) -> np.ndarray:
        rig.reward(a, b)
        self.note(rig, a, b)
        # the feature is -level: its change a -> b is level(a) - level(b), positive toward the goal
        return self._error[tuple(a.seqs)] - self._error[tuple(b.seqs)]

    def desired(self, b: Capture) -> np.ndarray | None:
        return self._error[tuple(b.seqs)]  # e = f* - f with f = -level and f* = 0 at the goal level


FALLBACK_SHARE = 0.5
"""``--learned-signal auto`` falls back on the reward only where the potential's least error is still over
this share of its error at the start (AutoLearnedTaskFunction.fallback)."""


class AutoLearnedTaskFunction:
    """The potential where the reward service sends level gaps (models with a goal level and state
    input), else the reward: chosen at the start of each run from the first reply. A potential run
    that stalls goes on on the reward (``fallback``)."""

    needs_images = False
    goal_valid = True

    def __init__(self, tolerance: float, optimum_error: float) -> None:
        self._potential = LearnedPotentialTaskFunction(tolerance, optimum_error)
        self._reward = LearnedTaskFunction()
        self.chosen: LearnedTaskFunction | LearnedPotentialTaskFunction = self._reward

    def start(self, rig: Rig, first: Capture) -> int:
        d = self._reward.start(rig, first)  # R(a -> a): its reply tells whether level gaps come
        self.chosen = self._potential if getattr(rig, "last_level_gap", None) is not None else self._reward
        if self.chosen is self._potential:
            self._potential.note(rig, first, first)
        log.info("servoing on the learned %s", "potential" if self.chosen is self._potential else "reward")
        return d

    @property
    def target(self) -> str:
        return self.chosen.target

    @property
    def uvs_overrides(self) -> dict:
        return getattr(self.chosen, "uvs_overrides", {})

    def observe(self, rig: Rig, a: Capture, b: Capture) -> np.ndarray:
        return self.chosen.observe(rig, a, b)

    def desired(self, b: Capture) -> np.ndarray | None:
        return self.chosen.desired(b)

    def to_goal(self, rig: Rig) -> np.ndarray | None:
        return self.chosen.to_goal(rig) if self.chosen is self._reward else None

    def fallback(self) -> LearnedTaskFunction | None:
        """Where the potential found no way on (run_servo) and made less than half its way (the least
        error seen over FALLBACK_SHARE of the start's), the reward: far from the goal the least-squares
        step on every output of every view can stall where the reward still climbs (make demo's far
        starts, reports/archive/services19). A run that stopped at the error's floor near the goal stays
        stopped: there the reward only spent the steps left on probes (plug_in, reports/archive/services20).
        None where the run was on the reward."""
        p = self._potential
        if self.chosen is not p or p.start_norm is None or p.best_norm <= FALLBACK_SHARE * p.start_norm:
            return None
        return self._reward


def learned_task_function(signal: str, *, level_tolerance: float, level_optimum: float):
    """The learned task function a controller servos on (``--learned-signal``): the reward, the
    potential, or auto (the potential where the models tell their goal level, else the reward)."""
    if signal == "potential":
        return LearnedPotentialTaskFunction(level_tolerance, level_optimum)
    if signal == "auto":
        return AutoLearnedTaskFunction(level_tolerance, level_optimum)
    if signal != "reward":
        raise ValueError(f"unknown learned signal {signal!r}: reward, potential or auto")
    return LearnedTaskFunction()


@dataclass
class StepRecord:
    move: int
    kind: str
    phase: str
    dq: list[float]
    r: list[float]
    accumulated_reward: float
    goal_gap: float | None = None  # the largest view's mean R(b -> goal), where the models know it
    pixel_error: float | None = None
    error_3d_m: float | None = None
    robot_time_s: float = 0.0  # robot time (sum of settle times) after this move


@dataclass(frozen=True)
class WarmStart:
    """A J0 from a finished run, for the next run on the same robot and cameras (checked by one move)."""

    key: tuple
    J: np.ndarray


def warm_key(desc: RobotDesc, target: str, d: int) -> tuple:
    return (desc.robot, desc.joint_names, desc.task_joints, target, d)


@dataclass
class ServoResult:
    stop_reason: str
    steps: int
    moves: int
    j0_moves: int
    j0_time_s: float
    reestimates: int
    records: list[StepRecord] = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    start: Truth | None = None
    end: Truth | None = None
    wall_s: float = 0.0
    j0_source: str = "probes"
    probe_kinds: dict[str, int] = field(default_factory=dict)
    """Probe moves by purpose (UVS.probe_kinds): where the J0 robot time went."""
    warm_start: WarmStart | None = None
    """The J the servo started servoing with, to warm-start the next run; None unless it converged."""
    fallback_after: int | None = None
    """Servo steps after which the task function's fallback took over (run_servo); None: it did not."""

    def move_kinds(self) -> dict[str, int]:
        """Robot moves by kind: probe (J0 and checks), step (servo steps), return (undo and back to best)."""
        kinds = {"probe": 0, "step": 0, "return": 0}
        for r in self.records:
            kinds[r.kind] = kinds.get(r.kind, 0) + 1
        return kinds

    def time_to_success_s(self, limit_px: float = REPORT_SUCCESS_PX) -> float | None:
        """Robot time until the ground-truth pixel error fell under limit_px for good (None: not at the end)."""
        t = 0.0 if self.start is not None and self.start.pixel_error < limit_px else None
        for r in self.records:
            if r.pixel_error is None:
                return None
            if r.pixel_error >= limit_px:
                t = None
            elif t is None:
                t = r.robot_time_s
        return t

    def summary(self) -> ServoSummary:
        """What the controller's final status carries (schemas.messages.ServoSummary)."""
        return ServoSummary(
            stop_reason=self.stop_reason, steps=self.steps, moves=self.moves, j0_moves=self.j0_moves,
            j0_time_s=self.j0_time_s, reestimates=self.reestimates, wall_s=self.wall_s,
            j0_source=self.j0_source, move_kinds=self.move_kinds(), probe_kinds=self.probe_kinds,
            robot_time_s=self.records[-1].robot_time_s if self.records else 0.0, fallback_after=self.fallback_after,
            time_to_success_s=self.time_to_success_s(),
            start_pixel_error=None if self.start is None else self.start.pixel_error,
            start_error_3d_m=None if self.start is None else self.start.error_3d_m,
            pixel_error=None if self.end is None else self.end.pixel_error,
            error_3d_m=None if self.end is None else self.end.error_3d_m,
            timings=self.timings,
        )


class CycleTimer:
    """Per-section wall times of each move; summarised as median and p99 in milliseconds."""

    SECTIONS = ("command", "capture", "reward", "inference", "transport", "control")

    def __init__(self) -> None:
        self.samples: dict[str, list[float]] = {k: [] for k in self.SECTIONS}

    def add(self, section: str, seconds: float) -> None:
        self.samples[section].append(seconds)

    def summary(self) -> dict[str, dict[str, float]]:
        out = {}
        for k, v in self.samples.items():
            if v:
                a = np.asarray(v) * 1e3
                out[k] = {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "n": len(v)}
        return out


class RobotClock:
    """Robot time: the sum of settle times so far (J0 time is reported in it, as the paper does)."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


FALLBACK_STOPS = ("no_progress", "singular_jacobian")
"""Stops of a run that found no way on, after which a task function's ``fallback()`` takes over."""


def run_servo(
    rig: Rig,
    task_function: TaskFunction,
    settings: UVSSettings,
    *,
    should_stop: Callable[[], bool] = lambda: False,
    on_move: Callable[[UVS, StepRecord], None] | None = None,
    warm_start: WarmStart | None = None,
) -> ServoResult:
    """Servo until the UVS stops (converged, no progress, max steps, lost view) or `should_stop()`.

    ``warm_start``: the J0 of an earlier run; used (after a one-move check) when it was measured on
    the same robot, task joints, target kind and observation size. A task function with a
    ``fallback()`` (``--learned-signal auto``: the potential, then the reward) hands a run that
    stopped with no way on (FALLBACK_STOPS) to the task function it returns, from the pose the run
    went back to, for the servo steps left: one result, its moves and robot time over both."""
    clock, timer = RobotClock(), CycleTimer()  # one robot time and one set of cycle timings over both phases
    first = _run_phase(rig, task_function, settings, clock, timer, 0, should_stop, on_move, warm_start)
    fallback = getattr(task_function, "fallback", None)
    rest = settings.max_steps - first.steps
    if fallback is None or first.stop_reason not in FALLBACK_STOPS or rest < 1 or should_stop():
        return first
    then = fallback()
    if then is None:
        return first
    log.info("%s after %d steps: servoing on with the learned %s", first.stop_reason, first.steps, then.target)
    second = _run_phase(rig, then, settings.model_copy(update={"max_steps": rest}), clock, timer, first.moves,
                        should_stop, on_move, None)
    return ServoResult(
        stop_reason=second.stop_reason, steps=first.steps + second.steps, moves=first.moves + second.moves,
        j0_moves=first.j0_moves + second.j0_moves, j0_time_s=first.j0_time_s + second.j0_time_s,
        reestimates=first.reestimates + second.reestimates, records=first.records + second.records,
        timings=second.timings, start=first.start, end=second.end, wall_s=first.wall_s + second.wall_s,
        j0_source=first.j0_source,
        probe_kinds={k: first.probe_kinds.get(k, 0) + second.probe_kinds.get(k, 0)
                     for k in first.probe_kinds.keys() | second.probe_kinds.keys()},
        fallback_after=first.steps,
        # the first phase's J0 is not what this run ended on; the next run probes its own
        warm_start=None)


def _run_phase(rig: Rig, task_function: TaskFunction, settings: UVSSettings, clock: RobotClock, timer: CycleTimer,
               moves: int, should_stop: Callable[[], bool], on_move: Callable[[UVS, StepRecord], None] | None,
               warm_start: WarmStart | None) -> ServoResult:
    """One UVS run of `task_function` on `clock` (robot time so far) adding to `timer`, its moves numbered
    after `moves`."""
    t_wall = time.perf_counter()
    desc = rig.robot()
    idx = desc.task_index
    a = rig.capture(task_function.needs_images)
    try:
        d = task_function.start(rig, a)
        desired = task_function.desired(a)
    except FeatureError as exc:  # the engineered baseline sees no object at the start: nothing to servo on
        log.warning("object out of view at the start (%s): no move made", exc)
        start = rig.truth()
        return ServoResult(stop_reason="lost_view", steps=0, moves=0, j0_moves=0, j0_time_s=0.0, reestimates=0,
                           start=start, end=start, wall_s=time.perf_counter() - t_wall)
    settings = settings.model_copy(update={"target": task_function.target, **getattr(task_function, "uvs_overrides", {})})
    moves0 = moves
    key = warm_key(desc, task_function.target, d)
    # Error target only: a feature Jacobian carries over between nearby starts. A learned reward's J0
    # is the direction to the goal from the pose it was probed at; from another start, one progressing
    # check move does not show it still points there: warm-started learned runs fell from 2/3 to 0-1/3
    # (make demo's draw, reports/archive/taskfn11).
    warm_J = (warm_start.J if warm_start is not None and warm_start.key == key and task_function.target == "error"
              else None)
    uvs = UVS(settings, n_joints=len(idx), d=d, clock=clock, views=len(a.seqs) if d % len(a.seqs) == 0 else 1,
              warm_J=warm_J)
    if desired is not None:
        uvs.set_desired(desired, valid=getattr(task_function, "goal_valid", True))
    to_goal = getattr(task_function, "to_goal", None) if settings.use_goal_gap else None
    to_goal = to_goal or (lambda _rig: None)
    gap = to_goal(rig)  # start() scored R(a -> a), which carries a's goal gap
    if gap is not None:
        uvs.set_goal_gap(gap)
    j0: np.ndarray | None = None
    start = rig.truth()
    records: list[StepRecord] = []
    while not should_stop():
        t0 = time.perf_counter()
        move = uvs.next_move()
        if move is None:
            break
        q0 = rig.q()
        q_target = q0.copy()
        q_target[idx] += move.dq
        t1 = time.perf_counter()
        settled = rig.move(q_target)
        clock.t += settled.settle_s
        t2 = time.perf_counter()
        b = rig.capture(task_function.needs_images)
        t3 = time.perf_counter()
        moves += 1
        applied = settled.q[idx] - q0[idx]
        try:
            r = task_function.observe(rig, a, b)
            check_in_view(rig, settings.min_object_share)
            gap = to_goal(rig)
            t4 = time.perf_counter()
            desired = task_function.desired(b)
        except FeatureError as exc:  # the engineered baseline lost its blobs (occlusion, out of view)
            log.warning("object out of view (%s): back to the best pose, then stop", exc)
            uvs.lost_view(applied)
            r, gap, desired, t4 = np.zeros(uvs.d), None, None, time.perf_counter()
        except OutOfView as exc:  # the object left a model's input: that move's reward means nothing
            log.info("object out of view (%s): the move is undone", exc)
            uvs.unseen(applied)
            r, gap, desired, t4 = np.zeros(uvs.d), None, None, time.perf_counter()
        else:
            uvs.observe(applied, r, gap)
        t5 = time.perf_counter()
        timer.add("command", t2 - t1)
        timer.add("capture", t3 - t2)
        timer.add("reward", t4 - t3)
        infer = getattr(rig, "last_infer_ms", None)
        if infer is not None:
            timer.add("inference", infer / 1e3)
            timer.add("transport", max(t4 - t3 - infer / 1e3, 0.0))
        timer.add("control", (t1 - t0) + (t5 - t4))
        if desired is not None and uvs.phase != "done":
            uvs.set_desired(desired, valid=getattr(task_function, "goal_valid", True))
        if j0 is None and uvs.phase == "servoing":
            j0 = uvs.J.copy()
        truth = rig.truth()
        status = uvs.status()
        rec = StepRecord(move=moves, kind=move.kind, phase=uvs.phase, dq=[float(x) for x in applied],
                         r=[float(x) for x in r], accumulated_reward=float(status.get("accumulated_reward", 0.0)),
                         goal_gap=None if gap is None else float(np.max(uvs.goal_gap)),
                         pixel_error=None if truth is None else truth.pixel_error,
                         error_3d_m=None if truth is None else truth.error_3d_m, robot_time_s=clock.t)
        records.append(rec)
        if on_move is not None:
            on_move(uvs, rec)
        a = b
    if uvs.phase != "done":
        uvs.stop("stopped")
    return ServoResult(stop_reason=uvs.stop_reason or "stopped", steps=uvs.step, moves=moves - moves0, j0_moves=uvs.j0_moves,
                       j0_time_s=uvs.j0_time_s, reestimates=uvs.reestimates, records=records,
                       timings=timer.summary(), start=start, end=rig.truth(), wall_s=time.perf_counter() - t_wall,
                       j0_source=uvs.j0_source, probe_kinds=dict(uvs.probe_kinds),
                       # Only a run that reached its goal by its own evidence hands its J0 on.
                       warm_start=None if j0 is None or uvs.stop_reason != "converged" else WarmStart(key, j0))
