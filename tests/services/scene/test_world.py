import numpy as np
import pytest

from services.scene import TASKS, InvalidCommand, NoRobot, SceneSpec, SnapshotMismatch, UnsupportedTask, World
from services.scene.cameras import CAMERAS, project


@pytest.fixture(scope="module")
def arm():
    return World(SceneSpec(robot="arm6", task="stack_blocks", seed=1))


@pytest.mark.parametrize("robot", ["arm6", "gantry3"])
@pytest.mark.parametrize("task", sorted(TASKS))
def test_every_task_starts_away_and_reaches_its_goal(robot, task):
    if robot == "gantry3" and TASKS[task].dof == 6:
        with pytest.raises(UnsupportedTask):
            World(SceneSpec(robot=robot, task=task))
        return
    w = World(SceneSpec(robot=robot, task=task, seed=2))
    assert len(w.task.controlled_joints) == (6 if TASKS[task].dof == 6 else 3)
    start = w.errors()
    assert start.pixel >= TASKS[task].min_start_px and 0.05 < start.metric_m < 0.25
    w.set_target(w.goal_q)
    settle_s = w.settle(max_time=3.0)
    end = w.errors()
    assert 0 < settle_s < 3.0
    assert end.pixel < 2.0 and end.metric_m < 0.002, end
    if TASKS[task].dof == 6:
        assert end.angle_deg < 1.0


def test_reset_is_seeded(arm):
    a = arm.reset(5).copy()
    b = arm.reset(6).copy()
    assert not np.allclose(a, b)
    assert np.allclose(arm.reset(5), a)


def test_clamp_and_limits_are_honoured_by_settle(arm):
    arm.reset(1)
    wild = arm.upper + 1.0
    applied = arm.set_target(wild)
    assert np.allclose(applied, arm.upper)
    arm.settle(max_time=4.0)
    assert (arm.q <= arm.upper + 2e-3).all()
    step = arm.clamp(arm.target - 1.0, max_step=0.05)
    assert np.allclose(step, np.clip(arm.target - 0.05, arm.lower, arm.upper))


@pytest.mark.parametrize("bad", [[0.0] * 5, [np.nan] * 6, [0, 0, np.inf, 0, 0, 0], [[0.0] * 6]])
def test_bad_commands_are_rejected(arm, bad):
    before = arm.target
    with pytest.raises(InvalidCommand):
        arm.set_target(bad)
    assert np.allclose(arm.target, before)


def test_ik_reaches_a_point_with_task_joints(arm):
    goal = arm.goal_pos + np.array([0.03, -0.02, 0.05])
    arm.reset(0)
    q = arm.solve_ik(goal, q0=arm.goal_q)
    arm.teleport(q)
    assert np.linalg.norm(arm.object_pos - goal) < 1e-3
    # wrist joints (not moved by the 3-DOF task) kept their values
    assert np.allclose(q[3:], arm.goal_q[3:])


def test_errors_use_the_camera_model(arm):
    arm.reset(3)
    e = arm.errors()
    assert np.allclose(e.object_px, project(CAMERAS["main"], arm.object_pos))
    assert e.pixel == pytest.approx(np.linalg.norm(np.subtract(e.object_px, e.goal_px)))
    assert 0.0003 < arm.metres_per_pixel() < 0.0015


def test_snapshot_round_trip_and_mismatch(arm):
    arm.reset(4)
    snap = arm.snapshot()
    other = World(SceneSpec(robot="arm6", task="stack_blocks", seed=1))
    other.apply(snap)
    assert np.allclose(other.object_pos, arm.object_pos)
    wrong = World(SceneSpec(robot="arm6", task="plug_in"))
    with pytest.raises(SnapshotMismatch):
        wrong.apply(snap)
    with pytest.raises(SnapshotMismatch):
        other.apply({**snap, "qpos": snap["qpos"][:-1]})


def test_world_needs_a_robot():
    with pytest.raises(NoRobot):
        World(SceneSpec(task="stack_blocks", carrier="hand"))


def test_workspace_box_holds_starts_and_goal(arm):
    u0, v0, u1, v1 = arm.workspace_box()
    assert u1 - u0 == v1 - v0 and 0 <= u0 < u1 <= 580 and 0 <= v0 < v1 <= 580
    for seed in range(8):
        arm.reset(seed)
        e = arm.errors()
        for u, v in (e.object_px, e.goal_px):
            assert u0 <= u <= u1 and v0 <= v <= v1


def _settle_by_properties(w: World, max_time: float, tol: float, vel_tol: float) -> float:
    """settle() as it read before its loop bound the arrays once: the reference for its exactness."""
    import mujoco

    t0 = w.data.time
    while w.data.time - t0 < max_time - 0.5 * w.model.opt.timestep:
        if np.max(np.abs(w.q - w.target)) < tol and np.max(np.abs(w.qd)) < vel_tol:
            break
        mujoco.mj_step(w.model, w.data)
    return float(w.data.time - t0)


@pytest.mark.parametrize("robot", ["arm6", "gantry3"])
def test_settle_stops_on_the_same_physics_step_as_the_plain_check(robot):
    a, b = (World(SceneSpec(robot=robot, task="stack_blocks", seed=3)) for _ in range(2))
    rng = np.random.default_rng(0)
    for i in range(12):
        q = a.q + rng.normal(0, 0.02, a.dof)
        a.set_target(q)
        b.set_target(q)
        # a short bound on some moves: a settle cut off by time must stop at the same step too
        limit = 0.05 if i % 3 == 0 else 2.0
        assert a.settle(limit, 2e-4, 5e-3) == _settle_by_properties(b, limit, 2e-4, 5e-3)
        assert np.array_equal(a.data.qpos, b.data.qpos) and np.array_equal(a.data.qvel, b.data.qvel)


def test_a_joint_selection_reads_alike_as_a_slice_or_an_index():
    from services.scene.world import _as_slice

    x = np.arange(10.0)
    for index in ([0, 1, 2, 3], [2, 3, 4], [0, 2, 3], [5, 4], [7]):
        sel = _as_slice(np.array(index))
        assert np.array_equal(x[sel], x[np.array(index)])
    assert isinstance(_as_slice(np.array([2, 3, 4])), slice) and not isinstance(_as_slice(np.array([0, 2])), slice)
