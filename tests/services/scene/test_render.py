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
