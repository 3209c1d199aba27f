"""Colour-blob features on synthetic images drawn with OpenCV, and the baseline loop they feed."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from services.controller.features import (
    BlobNotFound,
    ColourMatch,
    FeatureError,
    PointToPoint,
    PointToPointSettings,
    blob_centroid,
    colour_mask,
    find_blob,
)
from services.controller.uvs import UVS, UVSSettings, closed_loop

RED = (200, 40, 40)
BLUE = (40, 60, 190)
GREY_BG = (90, 90, 90)


def canvas(size: int = 160, bg=GREY_BG) -> np.ndarray:
    img = np.empty((size, size, 3), np.uint8)
    img[:] = bg
    return img


def box(img: np.ndarray, x0: int, y0: int, x1: int, y1: int, rgb) -> np.ndarray:
    cv2.rectangle(img, (x0, y0), (x1, y1), tuple(int(c) for c in rgb), thickness=-1)
    return img


def test_centroid_of_a_filled_rectangle_is_its_centre():
    img = box(canvas(), 30, 50, 69, 79, RED)  # inclusive corners: 40 x 30 pixels
    for mode, tol in (("chroma", 10.0), ("rgb", 30.0)):
        u, v = blob_centroid(img, RED, tol=tol, mode=mode)
        assert (u, v) == pytest.approx((49.5, 64.5))
    blob = find_blob(img, RED)
    assert (blob.area, blob.x, blob.y, blob.w, blob.h) == (1200, 30, 50, 40, 30)


def test_largest_component_wins_over_specks_of_the_same_colour():
    img = box(canvas(), 100, 100, 129, 129, RED)
    rng = np.random.default_rng(0)
    for x, y in rng.integers(0, 80, size=(40, 2)):
        img[y, x] = RED  # texture specks
    box(img, 5, 5, 12, 12, RED)  # and a smaller red thing
    assert blob_centroid(img, RED) == pytest.approx((114.5, 114.5))


def test_chroma_mode_survives_shading_and_rejects_other_hues():
    img = canvas()
    box(img, 40, 40, 79, 59, RED)  # lit top face
    box(img, 40, 60, 79, 99, tuple(int(0.45 * c) for c in RED))  # shaded front face, same hue
    box(img, 100, 40, 139, 99, (220, 120, 40))  # orange: similar, but another hue (17 degrees)
    mask = colour_mask(img, RED)
    assert mask[50, 60] and mask[80, 60]
    assert not mask[60, 120]
    assert blob_centroid(img, RED) == pytest.approx((59.5, 69.5))
    # A per-channel test at a tolerance that keeps orange out loses the shaded face.
    assert blob_centroid(img, RED, tol=40, mode="rgb") == pytest.approx((59.5, 49.5))


def test_missing_or_too_small_blob_is_none():
    img = canvas()
    assert blob_centroid(img, RED) is None
    img[10, 10] = RED
    assert find_blob(img, RED, ColourMatch(min_area=4)) is None
    assert blob_centroid(canvas(bg=(0, 0, 0)), RED) is None  # black: no hue, never red


def test_bad_images_and_settings_are_named():
    with pytest.raises(FeatureError, match="HxWx3 uint8"):
        blob_centroid(np.zeros((10, 10), np.uint8), RED)
    with pytest.raises(FeatureError, match="HxWx3 uint8"):
        blob_centroid(np.zeros((10, 10, 3), np.float32), RED)
    with pytest.raises(FeatureError, match=r"rgb=\(300, 0, 0\)"):
        blob_centroid(canvas(), (300, 0, 0))
    with pytest.raises(ValidationError, match=r"tol=120.0 is out of range \(0, 90.0\]"):
        ColourMatch(tol=120)
    with pytest.raises(ValidationError, match="must differ"):
        PointToPointSettings(object_rgb=RED, target_rgb=RED)


def scene(obj_centre: tuple[int, int], size: int = 160, target=(80, 120, 40, 20)) -> np.ndarray:
    """A blue target block (cx, cy, w, h) and a red 16x16 object at obj_centre."""
    img = canvas(size)
    cx, cy, w, h = target
    box(img, cx - w // 2, cy - h // 2, cx + w // 2 - 1, cy + h // 2 - 1, BLUE)
    ox, oy = obj_centre
    box(img, ox - 8, oy - 8, ox + 7, oy + 7, RED)
    return img


def test_point_to_point_stacks_cameras_and_aims_above_the_target():
    p2p = PointToPoint(PointToPointSettings(object_rgb=RED, target_rgb=BLUE))
    main = scene((40, 40))
    side = scene((120, 30), target=(60, 100, 30, 30))
    m = p2p.measure([main, side])
    np.testing.assert_allclose(m.f, [39.5, 39.5, 119.5, 29.5])
    # Target top-centre raised by half the object's 16 px height.
    np.testing.assert_allclose(m.f_star, [79.5, 119.5 - 10 - 8, 59.5, 99.5 - 15 - 8])
    np.testing.assert_allclose(m.e, m.f_star - m.f)
    shifted = PointToPoint(PointToPointSettings(object_rgb=RED, target_rgb=BLUE, offset_px=(2.0, -3.0)))
    np.testing.assert_allclose(shifted.goal([main]), [81.5, 98.5])


def test_a_hidden_blob_names_the_camera_and_a_frozen_goal_is_reused():
    p2p = PointToPoint(PointToPointSettings(object_rgb=RED, target_rgb=BLUE))
    goal = p2p.goal([scene((40, 40))])
    hidden = canvas()
    box(hidden, 70, 110, 89, 129, BLUE)
    with pytest.raises(BlobNotFound, match="object blob .* camera 1"):
        p2p.measure([scene((40, 40)), hidden], goal=np.concatenate([goal, goal]))
    # The object in front of the target hides part of it; the goal measured earlier still holds.
    m = p2p.measure([scene((80, 115))], goal=goal)
    np.testing.assert_allclose(m.f_star, goal)
    with pytest.raises(FeatureError, match="camera count"):
        p2p.measure([scene((40, 40))], goal=np.zeros(4))


def test_engineered_servo_on_rendered_images_reaches_the_goal():
    """The whole baseline: draw the scene for joint q, segment it, servo on the blob error."""
    A = np.array([[300.0, -60.0, 40.0], [50.0, 250.0, -90.0]])  # unknown to the servo
    p2p = PointToPoint(PointToPointSettings(object_rgb=RED, target_rgb=BLUE))

    def render(q):
        u, v = np.array([40.0, 40.0]) + A @ q
        return scene((int(round(u)), int(round(v))))

    goal = p2p.goal([render(np.zeros(3))])
    uvs = UVS(UVSSettings(target="error", step_rule="pinv", tolerance=1.5), n_joints=3, d=2)
    trace = closed_loop(
        uvs,
        np.zeros(3),
        lambda a, b: p2p.features([render(b)]) - p2p.features([render(a)]),
        error=lambda q: p2p.measure([render(q)], goal=goal).e,
    )
    assert uvs.stop_reason == "converged"
    assert np.linalg.norm(p2p.measure([render(trace.q[-1])], goal=goal).e) <= 1.5
    assert np.linalg.norm(goal - p2p.features([render(np.zeros(3))])) > 50


BLOCKS_XML = """
<mujoco>
  <visual><global offwidth="320" offheight="320"/></visual>
  <worldbody>
    <light pos="0.3 -0.5 1.5" dir="-0.2 0.3 -1" diffuse="0.8 0.8 0.8"/>
    <geom type="plane" size="1 1 0.1" rgba="0.55 0.5 0.45 1"/>
    <geom name="target" type="box" pos="0.1 0.05 0.04" size="0.04 0.04 0.04" rgba="0.15 0.25 0.75 1"/>
    <geom name="object" type="box" pos="-0.12 -0.05 0.15" size="0.02 0.02 0.02" rgba="0.8 0.15 0.15 1"/>
    <camera name="main" pos="0 -0.6 0.5" xyaxes="1 0 0 0 0.64 0.77" fovy="45"/>
  </worldbody>
</mujoco>"""


def test_chroma_blobs_in_a_mujoco_render_sit_on_the_projected_block_centres():
    """Real lighting shades a block's faces differently: chroma keeps the whole block, rgb a face."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    model = mujoco.MjModel.from_xml_string(BLOCKS_XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    try:
        renderer = mujoco.Renderer(model, 320, 320)
    except Exception as exc:  # no GL on this host: nothing to check the colours against
        pytest.skip(f"MuJoCo cannot render here: {exc}")
    renderer.update_scene(data, camera="main")
    img = renderer.render()
    renderer.close()

    cam = model.camera("main").id
    focal = 160 / np.tan(np.deg2rad(45) / 2)

    def projected(name):
        p = data.cam_xmat[cam].reshape(3, 3).T @ (data.geom(name).xpos - data.cam_xpos[cam])
        return np.array([160 + focal * p[0] / -p[2], 160 - focal * p[1] / -p[2]])

    for name in ("object", "target"):
        rgb = tuple(int(round(255 * c)) for c in model.geom(name).rgba[:3])
        chroma = find_blob(img, rgb)
        assert np.linalg.norm(np.array([chroma.u, chroma.v]) - projected(name)) < 0.1 * chroma.h
        top_face = find_blob(img, rgb, ColourMatch(mode="rgb", tol=40))
        assert top_face.area < 0.6 * chroma.area
