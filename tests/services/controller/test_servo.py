"""run_servo over rigs: every `converged` checked against the simulator's ground truth, the goal
features' validity, the return to the best pose when the object leaves the view, warm starts."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.tasks import SUCCESS_PX
from services.controller.engineered import EngineeredTaskFunction, point_to_point_for
from services.controller.features import BlobNotFound, PointToPoint, PointToPointSettings
from services.controller.servo import Capture, RobotDesc, Settled, Truth, run_servo
from services.controller.uvs import UVSSettings

RED, BLUE = (220, 30, 30), (30, 60, 220)


# ---------------------------------------------------------------------- a fake rig, no rendering


class LineRig:
    """Three joints move a point in the plane: f = F0 + A q (pixels); the truth is |f - goal|."""

    A = np.array([[300.0, -60.0, 40.0], [50.0, 250.0, -90.0]])
    F0 = np.array([100.0, 80.0])
    GOAL = np.array([130.0, 60.0])

    def __init__(self, view_radius_px: float = 1e9):
        self.qv = np.zeros(3)
        self.view_radius_px = view_radius_px
        self.seq = 0
        self.states: dict[int, np.ndarray] = {}

    def f(self, q: np.ndarray) -> np.ndarray:
        return self.F0 + self.A @ q

    def robot(self) -> RobotDesc:
        names = ("a", "b", "c")
        return RobotDesc("line", names, np.full(3, -3.0), np.full(3, 3.0), np.full(3, 0.1), names)

    def q(self) -> np.ndarray:
        return self.qv.copy()

    def move(self, q_target: np.ndarray) -> Settled:
        self.qv = np.asarray(q_target, float).copy()
        return Settled(q=self.qv.copy(), settle_s=0.5)

    def capture(self, with_images: bool) -> Capture:
        self.seq += 1
        self.states[self.seq] = self.qv.copy()
        return Capture(seqs=[self.seq])

    def reward(self, a: Capture, b: Capture) -> np.ndarray:
        raise AssertionError("the error target asks no reward")

    def truth(self) -> Truth:
        return Truth(pixel_error=float(np.linalg.norm(self.f(self.qv) - self.GOAL)), error_3d_m=0.0)


class PointFeatures:
    """Error-target task function on LineRig: the point is lost past view_radius_px from F0."""

    target = "error"
    needs_images = False
    goal_valid = True

    def _f(self, rig: LineRig, c: Capture) -> np.ndarray:
        f = rig.f(rig.states[c.seqs[0]])
        if np.linalg.norm(f - rig.F0) > rig.view_radius_px:
            raise BlobNotFound("object blob not found in camera 0")
        return f

    def start(self, rig, first):
        self.rig = rig
        return 2

    def observe(self, rig, a, b):
        return self._f(rig, b) - self._f(rig, a)

    def desired(self, b):
        return self.rig.GOAL - self._f(self.rig, b)


class PotentialRig(LineRig):
    """A learned task function with a known goal level: potential(q) = -|f(q) - goal| / 40 px, the
    reward R(a -> b) = tanh(potential(b) - potential(a)) (d = 3 alike) and the gap tanh(-potential(b))."""

    def potential(self, q: np.ndarray) -> float:
        return -float(np.linalg.norm(self.f(q) - self.GOAL)) / 40.0

    def reward(self, a: Capture, b: Capture) -> np.ndarray:
        qa, qb = self.states[a.seqs[0]], self.states[b.seqs[0]]
        self.last_to_goal = np.full(3, np.tanh(-self.potential(qb)))
        return np.full(3, np.tanh(self.potential(qb) - self.potential(qa)))


@pytest.mark.parametrize("use_gap", [True, False])
def test_the_goal_gap_decides_converged_unless_switched_off(use_gap):
    from services.controller.servo import LearnedTaskFunction

    rig = PotentialRig()
    res = run_servo(rig, LearnedTaskFunction(), UVSSettings(refine=True, max_steps=60, use_goal_gap=use_gap))
    gaps = [r.goal_gap for r in res.records if r.goal_gap is not None]
    if use_gap:
        assert res.stop_reason == "converged" and gaps
        assert np.tanh(-rig.potential(rig.qv)) <= 0.2  # where it stopped, the gap it trusted is small
        assert res.end.pixel_error < 0.2 * 40 * 1.1  # and the truth agrees: about tol x 40 px
    else:
        assert not gaps  # the servo ran on the probes alone, as for a model without a goal level


def test_a_learned_run_probes_its_own_j0_even_when_offered_a_warm_start():
    """A learned reward's J0 points to the goal from where it was probed, not from another start."""
    from services.controller.servo import LearnedTaskFunction

    settings = UVSSettings(refine=True, max_steps=60)
    first = run_servo(PotentialRig(), LearnedTaskFunction(), settings)
    assert first.stop_reason == "converged" and first.warm_start is not None
    second = run_servo(PotentialRig(), LearnedTaskFunction(), settings, warm_start=first.warm_start)
    assert second.j0_source == "probes" and second.j0_moves >= first.j0_moves > 1


class LevelRig(PotentialRig):
    """PotentialRig far out: potential(q) = -|f(q) - goal| / 4 px, so R(a -> b) and the goal gap are
    saturated (+-1) for all but the last pixels, and the reward service also sends the level gap
    goal level - potential(b), unsquashed, with a floor of 0.3 at the goal (the robot's view of the
    goal need not score the demos' goal level)."""

    def potential(self, q: np.ndarray) -> float:
        return -float(np.linalg.norm(self.f(q) - self.GOAL)) / 4.0 - 0.3

    def reward(self, a: Capture, b: Capture) -> np.ndarray:
        r = super().reward(a, b)
        self.last_level_gap = np.full(3, -self.potential(self.states[b.seqs[0]]))
        return r


def test_the_potential_servo_needs_one_j0_where_the_reward_saturates_and_stops_at_the_goal():
    from services.controller.servo import LearnedPotentialTaskFunction, LearnedTaskFunction

    settings = UVSSettings(refine=True, max_steps=60)
    pot = run_servo(LevelRig(), LearnedPotentialTaskFunction(tolerance=0.3, optimum_error=1.0), settings)
    # per view sqrt(3) (0.3 + px / 4) <= 1: within 1.1 px of the goal, checked against the truth
    assert pot.stop_reason == "converged" and pot.end.pixel_error < 1.2
    assert pot.probe_kinds == {"j0": 4}  # one J0, no re-probes: Broyden carries the run
    reward = run_servo(LevelRig(), LearnedTaskFunction(), settings)
    assert reward.j0_moves > pot.j0_moves  # the saturated reward re-probes after its bad steps
    # the floor (0.3 x sqrt(3) per view) is above the early-stop tolerance: the optimum rule decides
    strict = run_servo(LevelRig(), LearnedPotentialTaskFunction(tolerance=0.3, optimum_error=0.0), settings)
    assert strict.stop_reason == "no_progress" and strict.end.pixel_error < 1.2 and strict.moves > pot.moves


def test_auto_servos_on_the_potential_where_the_models_send_level_gaps_else_on_the_reward():
    from services.controller.servo import learned_task_function

    on_level = learned_task_function("auto", level_tolerance=0.3, level_optimum=1.0)
    res = run_servo(LevelRig(), on_level, UVSSettings(refine=True, max_steps=60))
    assert on_level.target == "error" and res.stop_reason == "converged" and res.probe_kinds == {"j0": 4}
    on_reward = learned_task_function("auto", level_tolerance=0.3, level_optimum=0.8)
    res = run_servo(PotentialRig(), on_reward, UVSSettings(refine=True, max_steps=60))
    assert on_reward.target == "reward" and res.stop_reason == "converged"
    with pytest.raises(ValueError, match="unknown learned signal"):
        learned_task_function("gradient", level_tolerance=0.3, level_optimum=0.8)


class StallRig(PotentialRig):
    """PotentialRig whose level gap is flat (5 everywhere) more than 20 px from the goal, as a
    potential that tells nothing far out: the potential servo finds no way on there, the reward does."""

    def reward(self, a: Capture, b: Capture) -> np.ndarray:
        r = super().reward(a, b)
        px = float(np.linalg.norm(self.f(self.states[b.seqs[0]]) - self.GOAL))
        self.last_level_gap = np.full(3, 5.0 if px > 20 else px / 4.0)
        return r


def test_auto_goes_on_on_the_reward_where_the_potential_finds_no_way_on():
    from services.controller.servo import LearnedPotentialTaskFunction, learned_task_function

    settings = UVSSettings(refine=True, max_steps=60)
    alone = run_servo(StallRig(), LearnedPotentialTaskFunction(tolerance=0.3, optimum_error=1.0), settings)
    assert alone.stop_reason in ("no_progress", "singular_jacobian") and alone.end.pixel_error > 20
    auto = learned_task_function("auto", level_tolerance=0.3, level_optimum=1.0)
    res = run_servo(StallRig(), auto, settings)
    assert res.fallback_after == alone.steps and res.stop_reason == "converged"
    assert res.end.pixel_error < 0.2 * 40 * 1.1  # the reward's goal gap, checked against the truth
    # one run: moves, steps and robot time over both signals, the moves numbered on
    assert res.moves == len(res.records) > alone.moves and res.steps <= settings.max_steps
    assert [r.move for r in res.records] == list(range(1, res.moves + 1))
    assert all(b.robot_time_s >= a.robot_time_s for a, b in zip(res.records, res.records[1:], strict=False))
    assert res.summary().fallback_after == alone.steps
    assert res.timings["command"]["n"] == res.moves  # the cycle timings cover both signals' moves
    # a run that ends at its goal on the potential needs no fallback
    on_level = learned_task_function("auto", level_tolerance=0.3, level_optimum=1.0)
    assert run_servo(LevelRig(), on_level, settings).fallback_after is None


class FloorRig(LevelRig):
    """LevelRig whose level gap keeps a floor of 2 at the goal, above --level-optimum: the potential
    servo gets there and stops no_progress (plug_in's models score the robot's goal so, reports/archive/services19)."""

    def reward(self, a: Capture, b: Capture) -> np.ndarray:
        r = super().reward(a, b)
        self.last_level_gap = self.last_level_gap + 1.7
        return r


def test_auto_stays_stopped_where_the_potential_stalled_at_its_floor_near_the_goal():
    from services.controller.servo import learned_task_function

    auto = learned_task_function("auto", level_tolerance=0.3, level_optimum=1.0)
    res = run_servo(FloorRig(), auto, UVSSettings(refine=True, max_steps=60))
    # most of the way made (the error from about 19 to its floor of 3.5): the reward would only spend
    # the steps left on probes, so none is taken over, and the truth says it is at the goal
    assert res.stop_reason == "no_progress" and res.fallback_after is None and res.end.pixel_error < 2.0


def test_the_potential_servo_refuses_models_without_a_level_gap():
    from services.controller.servo import LearnedPotentialTaskFunction, ServoError

    with pytest.raises(ServoError, match="level_gap"):
        run_servo(PotentialRig(), LearnedPotentialTaskFunction(tolerance=0.3, optimum_error=0.8), UVSSettings())


class CroppedPotentialRig(PotentialRig):
    """PotentialRig whose camera crop ends at f_x = 110 px (the goal is at 130): past it the model's
    input shows none of the object, and the reward it gives there means nothing."""

    EDGE_PX = 110.0

    def reward(self, a: Capture, b: Capture) -> np.ndarray:
        r = super().reward(a, b)
        self.last_object_share = {"main": 0.0 if self.f(self.states[b.seqs[0]])[0] > self.EDGE_PX else 1.0}
        return r


def test_when_the_object_leaves_a_models_input_the_learned_servo_returns_and_says_so():
    from services.controller.servo import LearnedTaskFunction

    rig = CroppedPotentialRig()
    res = run_servo(rig, LearnedTaskFunction(), UVSSettings(refine=True, max_steps=60, min_object_share=0.25))
    assert res.stop_reason == "lost_view"
    assert rig.f(rig.qv)[0] <= rig.EDGE_PX and res.records[-1].kind == "return"  # back where it is seen
    # a rig that cannot tell how much of the object is seen (None) is servoed as before
    class Unknown(CroppedPotentialRig):
        def reward(self, a, b):
            r = super().reward(a, b)
            self.last_object_share = {"main": None}
            return r

    on = UVSSettings(refine=True, max_steps=60, min_object_share=0.25)
    assert run_servo(Unknown(), LearnedTaskFunction(), on).stop_reason == "converged"
    off = UVSSettings(refine=True, max_steps=60)  # the default: not checked
    assert run_servo(CroppedPotentialRig(), LearnedTaskFunction(), off).stop_reason == "converged"


def test_converged_on_the_fake_rig_is_within_tolerance_of_the_truth():
    rig = LineRig()
    res = run_servo(rig, PointFeatures(), UVSSettings(tolerance=1.0))
    assert res.stop_reason == "converged" and res.end.pixel_error <= 1.0
    assert res.move_kinds() == {"probe": 4, "step": res.steps, "return": 0}
    assert res.probe_kinds == {"j0": 4} and res.summary().probe_kinds == {"j0": 4}  # where J0 time went
    assert res.time_to_success_s(20.0) is not None and res.time_to_success_s(20.0) <= 0.5 * res.moves


def test_when_the_object_leaves_the_view_the_servo_returns_to_the_best_pose_and_says_so():
    rig = LineRig(view_radius_px=20.0)  # the goal is 36 px away: out of view
    res = run_servo(rig, PointFeatures(), UVSSettings(tolerance=1.0))
    assert res.stop_reason == "lost_view"
    assert np.linalg.norm(rig.f(rig.qv) - rig.F0) <= 20.0  # back where the object is seen
    assert res.records[-1].kind == "return"
    # ... at the best pose the servo saw: the least error among the poses where it saw the object
    seen = [r.pixel_error for r in res.records if r.kind == "step" and r.pixel_error is not None
            and np.linalg.norm(rig.GOAL - rig.F0) - r.pixel_error <= 20.0 + 1e-9]
    assert res.end.pixel_error <= min(seen) + 1e-6


def test_a_warm_start_from_the_last_run_is_checked_by_one_move_and_saves_the_probes():
    first = run_servo(LineRig(), PointFeatures(), UVSSettings(tolerance=1.0))
    assert first.warm_start is not None and first.j0_moves == 4
    second = run_servo(LineRig(), PointFeatures(), UVSSettings(tolerance=1.0), warm_start=first.warm_start)
    assert second.j0_source == "warm" and second.j0_moves == 1 and second.stop_reason == "converged"
    assert second.j0_time_s < first.j0_time_s
    # a run that did not reach its goal hands no J0 on (here: the object leaves the view on the way)
    lost = run_servo(LineRig(view_radius_px=20.0), PointFeatures(), UVSSettings(tolerance=1.0))
    assert lost.stop_reason == "lost_view" and lost.warm_start is None


# -------------------------------------------------------------------- goal features' validity


def canvas(size: int = 160) -> np.ndarray:
    return np.full((size, size, 3), 128, np.uint8)


def scene(obj: tuple[int, int], target=(80, 120, 40, 20)) -> np.ndarray:
    img = canvas()
    cx, cy, w, h = target
    img[cy - h // 2: cy + h // 2, cx - w // 2: cx + w // 2] = BLUE
    img[obj[1] - 8: obj[1] + 8, obj[0] - 8: obj[0] + 8] = RED
    return img


@pytest.mark.parametrize(("obj", "valid"), [
    ((40, 40), True),  # clear of the target
    ((80, 104), True),  # resting on top: hides the target's top, not its bottom edge
    ((80, 122), False),  # in front of the target, down to its bottom edge
])
def test_goal_features_are_valid_only_when_taught_with_the_target_bottom_in_view(obj, valid):
    p2p = PointToPoint(PointToPointSettings(object_rgb=RED, target_rgb=BLUE))
    offsets = EngineeredTaskFunction.offsets_from_goal_images(p2p, [scene((80, 104))])
    taught, guess = EngineeredTaskFunction(p2p, offsets), EngineeredTaskFunction(p2p)
    for tf in (taught, guess):
        tf.start(None, Capture(seqs=[1], images=[scene(obj)]))
    assert taught.goal_valid == valid
    assert not guess.goal_valid  # a geometric guess of the goal never backs a convergence claim
    # The goal is pinned to the target's bottom edge, so the occluded goal image gives the true goal.
    tf = EngineeredTaskFunction(p2p, offsets)
    tf.start(None, Capture(seqs=[1], images=[scene((40, 40))]))
    np.testing.assert_allclose(tf.desired(Capture(seqs=[2], images=[scene((80, 104))])), 0.0, atol=1e-9)


def test_invalid_goal_features_are_remeasured_until_the_target_bottom_is_in_view():
    p2p = PointToPoint(PointToPointSettings(object_rgb=RED, target_rgb=BLUE))
    offsets = EngineeredTaskFunction.offsets_from_goal_images(p2p, [scene((80, 104))])
    tf = EngineeredTaskFunction(p2p, offsets)
    tf.start(None, Capture(seqs=[1], images=[scene((80, 122))]))
    assert not tf.goal_valid
    e = tf.desired(Capture(seqs=[2], images=[scene((40, 40))]))
    assert tf.goal_valid
    np.testing.assert_allclose(e, p2p.features([scene((80, 104))]) - p2p.features([scene((40, 40))]))


# --------------------------------------------------- the simulator: converged vs ground truth


def _engineered(rig, goal_from_render: bool) -> EngineeredTaskFunction:
    from services.controller.config import task_colours
    from tools.bench_servo import goal_offsets

    p2p = point_to_point_for(*task_colours(rig.spec.task))
    return EngineeredTaskFunction(p2p, goal_offsets(rig, p2p) if goal_from_render else None)


@pytest.mark.slow
def test_every_engineered_converged_in_the_simulator_is_at_the_goal():
    from tools.eval.simrig import SimRig

    rig = SimRig(cameras=("main", "left"), seed=300)
    ends, warm = [], None
    try:
        for seed in range(300, 305):
            rig.world.reset(seed)
            res = run_servo(rig, _engineered(rig, goal_from_render=True), UVSSettings(max_steps=60), warm_start=warm)
            warm = res.warm_start or warm
            truth = rig.truth()
            ends.append((res.stop_reason, truth.pixel_error, res.start.pixel_error, res.moves))
            if res.stop_reason == "converged":  # a claim the ground truth must back
                assert truth.pixel_error < SUCCESS_PX, ends
    finally:
        rig.close()
    assert all(end < start for _, end, start, _ in ends), ends
    assert sum(reason == "converged" for reason, *_ in ends) >= 4, ends  # measured: 5/5
    assert np.median([m for *_, m in ends]) <= 30, ends  # measured: 10


def test_no_object_in_view_at_the_start_stops_lost_view_without_moving():
    """It once escaped run_servo and ended the controller process mid-evaluation (plug_in_6dof)."""

    class StartsBlind(PointFeatures):
        def start(self, rig, first):
            self.rig = rig
            self._f(rig, first)  # the engineered baseline measures its features first
            return 2

    rig = LineRig(view_radius_px=1e-6)
    rig.qv = np.array([0.1, 0.0, 0.0])  # the point 30 px from F0: out of this rig's view
    res = run_servo(rig, StartsBlind(), UVSSettings(tolerance=1.0))
    assert res.stop_reason == "lost_view" and res.moves == 0 and res.records == []
    np.testing.assert_allclose(rig.q(), [0.1, 0.0, 0.0])  # never moved
    assert res.summary().stop_reason == "lost_view"
