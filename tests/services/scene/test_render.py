import numpy as np
import pytest

from services.scene import TASKS, VARIATIONS, Renderer, SceneSpec, SnapshotMismatch, World
from services.scene.cameras import CAMERAS, project


@pytest.mark.parametrize("task", sorted(TASKS))
def test_every_task_and_variation_renders(task):
    base = None
    for var in [None, *VARIATIONS]:
        with Renderer(SceneSpec(robot="arm6", task=task, variation=var), 48, 48) as r:
            imgs = [r.render(camera=cam) for cam in CAMERAS]
            for img in imgs:
                assert img.shape == (48, 48, 3) and img.dtype == np.uint8 and img.std() > 5
            both = np.concatenate(imgs).astype(int)
            if var is None:
                base = both
            else:  # every variation changes what the cameras see
                assert np.abs(both - base).sum() > 0, var


def test_same_spec_same_pixels_other_seed_other_start():
    w = World(SceneSpec(task="plug_in", seed=7))
    snap = w.snapshot()
    with Renderer(w.spec, 96, 96) as a, Renderer(w.spec, 96, 96) as b:
        assert np.array_equal(a.render(snap), b.render(snap))
        w.reset(8)
        assert not np.array_equal(a.render(snap), a.render(w.snapshot()))


def test_rendered_object_is_where_the_camera_model_projects_it():
    w = World(SceneSpec(task="stack_blocks", seed=3))
    with Renderer(w.spec, 290, 290) as r:
        img = r.render(w.snapshot()).astype(int)
    red = (img[..., 0] > 120) & (img[..., 1] < 60) & (img[..., 2] < 60)
    assert red.sum() > 30
    vs, us = np.nonzero(red)
    centroid = np.array([us.mean() + 0.5, vs.mean() + 0.5])
    expect = project(CAMERAS["main"], w.object_pos, 290, 290)
    assert np.linalg.norm(centroid - expect) < 6.0


def test_renderer_refuses_a_foreign_snapshot():
    snap = World(SceneSpec(task="stack_blocks")).snapshot()
    with Renderer(SceneSpec(task="screw_driver"), 32, 32) as r:
        with pytest.raises(SnapshotMismatch):
            r.render(snap)
        with pytest.raises(SnapshotMismatch):
            r.render(camera="top")


@pytest.mark.parametrize("robot", ["arm6", "gantry3"])
def test_hidden_carrier_is_exactly_the_robot_in_the_fill_gray(robot):
    from services.reward.preprocess import FOCUS_FILL
    from services.scene.render import CARRIER_FILL

    assert CARRIER_FILL == FOCUS_FILL  # training's occluders and the hidden carrier read alike
    w = World(SceneSpec(robot=robot, task="plug_in", seed=3))
    with Renderer(w.spec, 160, 160) as r:
        plain = r.render(w.snapshot()).astype(int)
        hidden = r.render(w.snapshot(), hide_carrier=True).astype(int)
        carrier = r.carrier_mask()
    changed = (plain != hidden).any(-1)
    assert carrier.mean() > 0.01  # the robot is in view
    assert not (changed & ~carrier).any()  # nothing but the carrier changes
    assert (hidden[carrier] == CARRIER_FILL).all()
    plug = (hidden[..., 0] > 150) & (hidden[..., 1] > 100) & (hidden[..., 2] < 60)
    assert plug.sum() > 5  # the held object is not the carrier: it stays in view


@pytest.mark.parametrize("task", ["plug_in", "screw_driver"])
def test_hidden_scene_keeps_exactly_the_object_and_the_target(task):
    from services.scene.render import CARRIER_FILL

    w = World(SceneSpec(robot="arm6", task=task, seed=3))
    with Renderer(w.spec, 160, 160) as r:
        plain = r.render(w.snapshot()).astype(int)
        hidden = r.render(w.snapshot(), hide_scene=True).astype(int)
        task_px, carrier = r._geom_mask(r.scene.task_geoms), r.carrier_mask()
    assert task_px.sum() > 30 and carrier.sum() > 30  # the object, the target and the robot are in view
    assert (hidden[task_px] == plain[task_px]).all()  # the object and target as rendered, whatever colour
    assert (hidden[~task_px] == CARRIER_FILL).all() and not (task_px & carrier).any()  # the robot is gone
    white = (plain[..., 0] > 200) & (plain[..., 1] > 200) & (plain[..., 2] > 190)
    if task == "plug_in":  # the white socket, which focus colours cannot pick out, stays
        assert (white & task_px).sum() > 20


def test_demo_hand_is_hidden_and_the_sidecar_says_so(tmp_path):
    import json

    from services.scene.demos import generate_demos, read_video

    kw = dict(seed=1, size=96, max_frames=12, progress=False, codec="lossless")
    [plain] = generate_demos("plug_in", 1, tmp_path / "plain", **kw)
    [hidden] = generate_demos("plug_in", 1, tmp_path / "hidden", hide_carrier=True, **kw)
    a, b = read_video(plain)[-1].astype(int), read_video(hidden)[-1].astype(int)
    changed = (a != b).any(-1)
    assert changed.mean() > 0.01 and (b[changed] == 128).all()  # the hand, and only gray where it was
    assert json.loads(hidden.with_suffix(".json").read_text())["carrier_hidden"] is True
    assert json.loads(plain.with_suffix(".json").read_text())["carrier_hidden"] is False
    [scene] = generate_demos("plug_in", 1, tmp_path / "scene", hide_scene=True, **kw)
    side = json.loads(scene.with_suffix(".json").read_text())
    assert side["scene_hidden"] is True and side["carrier_hidden"] is True
    c = read_video(scene)[-1].astype(int)
    assert (c == 128).all(-1).mean() > 0.5 and (c[changed] == 128).all()  # gray around it, the hand gone


@pytest.mark.parametrize("task", ["stack_blocks", "plug_in"])
def test_pixels_and_masks_are_mujocos_own(task):
    """Our offscreen pipeline reads what mujoco.Renderer reads: the same colours, and geom masks equal
    to its (id, type) segmentation (ours looks up only the geoms asked for, which is faster)."""
    import mujoco

    w = World(SceneSpec(robot="arm6", task=task, seed=5))
    with Renderer(w.spec, 120, 100) as r:
        ref = mujoco.Renderer(r.scene.model, 100, 120)
        try:
            for cam in CAMERAS:
                img = r.render(w.snapshot(), camera=cam)
                ref.update_scene(r.scene.data, cam)
                ref.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False  # ours: off unless asked
                assert np.array_equal(img, ref.render())
                ref.enable_segmentation_rendering()
                seg = ref.render()
                ref.disable_segmentation_rendering()
                for geoms in (r.scene.task_geoms, r.scene.carrier_geoms):
                    expect = (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & np.isin(seg[..., 0], geoms)
                    assert expect.sum() > 10
                    assert np.array_equal(r._geom_mask(geoms), expect)
        finally:
            ref.close()


@pytest.mark.parametrize("robot,carrier", [("arm6", "robot"), ("gantry3", "robot"), ("arm6", "hand"), ("arm6", "gripper-tool")])
def test_hidden_pixels_are_exactly_the_segmentation_passes(robot, carrier):
    """One flat-coloured pass hides the carrier or the scene on exactly the pixels a segmentation
    pass gives them, and leaves every other pixel as the plain render has it: every task, variation
    and camera, at two states."""
    from services.scene.render import CARRIER_FILL

    for task in sorted(TASKS):
        if robot == "gantry3" and TASKS[task].dof > 3:
            continue
        for var in [None, *VARIATIONS]:
            spec = SceneSpec(robot=robot, task=task, variation=var, seed=2, carrier=carrier)
            with Renderer(spec, 96, 80) as r:
                for k in range(2):
                    if carrier == "robot":
                        w = World(spec)
                        w.reset(2 + 7 * k)
                        r.scene.apply(w.snapshot())
                    else:  # a demonstrator's hand or tool holding the object at its goal, then off it
                        pos = r.scene.goal_pos + np.array([0.03, -0.02, 0.04]) * k
                        quat = np.array([1.0, 0.0, 0.0, 0.0])
                        r.scene.set_carrier(r.scene.carrier_pose_for(pos, quat), quat)
                    for cam in CAMERAS:
                        plain = r.render(camera=cam)
                        carrier_px, task_px = r.carrier_mask(), r._geom_mask(r.scene.task_geoms)
                        assert carrier_px.any() or cam != "main", (task, var, cam)
                        assert np.array_equal(r.render(camera=cam, hide_carrier=True),
                                              np.where(carrier_px[..., None], np.uint8(CARRIER_FILL), plain))
                        assert np.array_equal(r.render(camera=cam, hide_scene=True),
                                              np.where(task_px[..., None], plain, np.uint8(CARRIER_FILL)))


_RENDER_DIGEST = """
import hashlib, sys
from services.scene import Renderer, SceneSpec
from services.scene.render import render_on_one_core
render_on_one_core()
with Renderer(SceneSpec(task="stack_blocks", variation="background1", seed=3), 160, 160) as r:
    print(hashlib.sha256(r.render(camera="main").tobytes() + r.render(camera="left", hide_carrier=True).tobytes()).hexdigest())
"""


def test_rendering_on_one_core_gives_the_same_pixels():
    """render_on_one_core (evaluation rows and parallel demo jobs) must not change a pixel: the
    renderer's threads only split the frame between them. Each count in its own process (Mesa reads
    it once); LP_NUM_THREADS unset is render_on_one_core's own setting."""
    import os
    import subprocess
    import sys

    from tools.processes import ROOT

    digests = {}
    for threads in (None, "1", "2", "4"):
        env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
        if threads:
            env["LP_NUM_THREADS"] = threads
        out = subprocess.run([sys.executable, "-c", _RENDER_DIGEST], cwd=ROOT, env=env, capture_output=True,
                             text=True, timeout=120, check=True)
        digests[threads] = out.stdout.split()[-1]
    assert len(set(digests.values())) == 1, digests
