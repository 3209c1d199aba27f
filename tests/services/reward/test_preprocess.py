import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pydantic import ValidationError

from services.reward.preprocess import Preprocess, PreprocessError, PreprocessSettings, state_change


def frame(h=120, w=160, value=(10, 20, 30)):
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = value
    return img


def test_prep_shapes_gray_and_rgb():
    f = frame()
    assert Preprocess(size=32, colour="rgb").prep(f).shape == (3, 32, 32)
    out = Preprocess(size=32, colour="gray").prep(f)
    assert out.shape == (1, 32, 32) and out.dtype == np.uint8 and out.flags.c_contiguous


def test_rgb_channel_order_is_kept():
    out = Preprocess(size=16).prep(frame(value=(200, 100, 50)))
    assert tuple(out[:, 0, 0]) == (200, 100, 50)


def test_crop_takes_the_box_in_source_pixels():
    f = frame(value=(0, 0, 0))
    f[20:60, 40:120] = (255, 0, 0)  # the workspace
    out = Preprocess(size=16, crop=(40, 20, 120, 60)).prep(f)
    assert np.all(out[0] == 255) and np.all(out[1:] == 0)


def test_crop_that_does_not_fit_names_the_frame_size():
    with pytest.raises(PreprocessError, match="160x120"):
        Preprocess(size=16, crop=(0, 0, 200, 50)).prep(frame())


@pytest.mark.parametrize(
    "kwargs, text",
    [({"size": 4}, "size 4"), ({"gap": 0}, "gap 0"), ({"crop": (10, 0, 5, 5)}, "crop"), ({"colour": "hsv"}, "colour")],
)
def test_bad_settings_name_the_value(kwargs, text):
    with pytest.raises(ValidationError, match=text):
        PreprocessSettings(**kwargs)


def test_bad_frames_are_rejected():
    p = Preprocess(size=16)
    with pytest.raises(PreprocessError, match="uint8"):
        p.prep(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(PreprocessError, match="RGB"):
        p.prep(np.zeros((10, 10), np.uint8))


def test_state_change_wraps_like_subtract_modulo():
    a = np.array([[[10, 0, 255]]], np.uint8)
    b = np.array([[[5, 1, 0]]], np.uint8)
    assert state_change(a, b).tolist() == [[[251, 1, 1]]]


@settings(max_examples=50, deadline=None)
@given(arrays(np.uint8, (2, 3, 4)), arrays(np.uint8, (2, 3, 4)))
def test_state_change_is_modular_and_reverse_is_its_negation(a, b):
    ds_pos = state_change(a, b)
    assert np.array_equal(ds_pos, ((b.astype(int) - a.astype(int)) % 256).astype(np.uint8))
    ds_neg = state_change(b, a)
    assert np.array_equal(ds_neg, ((-ds_pos.astype(int)) % 256).astype(np.uint8))


@given(st.integers(0, 255))
def test_no_change_is_zero(v):
    a = np.full((1, 2, 2), v, np.uint8)
    assert not state_change(a, a).any()


def test_state_change_shape_mismatch():
    with pytest.raises(PreprocessError, match="equal shapes"):
        state_change(np.zeros((1, 2, 2), np.uint8), np.zeros((1, 3, 2), np.uint8))


RED_BLOCK, BLUE_TARGET = (0.85, 0.12, 0.10), (0.12, 0.32, 0.85)


def test_focus_keeps_object_and_target_colours_and_hides_the_carrier():
    """Shaded object and target survive; skin, a less saturated arm blue and the table turn gray."""
    patches = {  # RGB 0..255 of each 8 px stripe, as rendered under some light
        "red block lit": (217, 31, 26), "red block shaded": (110, 16, 13), "target": (31, 82, 217),
        "skin": (160, 110, 77), "dark skin": (82, 54, 36), "arm link": (51, 82, 140), "table": (200, 180, 150),
    }
    side = 16 * len(patches)  # square, so the resize keeps every pixel
    img = np.concatenate([np.full((16, side, 3), c, np.uint8) for c in patches.values()])
    out = Preprocess(size=side, focus=(RED_BLOCK, BLUE_TARGET)).prep(img).transpose(1, 2, 0)
    for i, (name, rgb) in enumerate(patches.items()):
        seen = tuple(int(v) for v in out[i * 16 + 8, side // 2])
        assert seen == (rgb if name in ("red block lit", "red block shaded", "target") else (128, 128, 128)), name


def test_focus_colour_too_pale_is_refused():
    with pytest.raises(ValidationError, match="too pale"):
        PreprocessSettings(focus=((0.93, 0.93, 0.90),))
    with pytest.raises(ValidationError, match="0..1"):
        PreprocessSettings(focus=((1.5, 0.0, 0.0),))


def test_focus_mask_is_the_hue_saturation_and_value_rule_on_every_pixel():
    """Every pixel of a random image (and of a crop, a strided view) is kept exactly when its OpenCV HSV
    hue is within the tolerance of a focus colour's (circularly), its saturation too, and it is not dark."""
    import cv2

    from services.reward.preprocess import (
        FOCUS_HUE_TOL,
        FOCUS_MIN_VALUE,
        FOCUS_SAT_TOL,
        focus_mask,
        focus_refs,
    )

    img = np.random.default_rng(0).integers(0, 256, (120, 150, 3), dtype=np.uint8)
    refs = focus_refs([(0.9, 0.2, 0.1), (0.1, 0.3, 0.8), (0.95, 0.1, 0.3)])  # the last hue wraps past 180
    for view in (img, img[10:100, 20:140]):
        hsv = cv2.cvtColor(np.ascontiguousarray(view), cv2.COLOR_RGB2HSV).astype(float)
        want = np.zeros(view.shape[:2], bool)
        for ref_h, ref_s in refs:
            dh = np.abs(hsv[..., 0] - ref_h)
            want |= (np.minimum(dh, 180 - dh) <= FOCUS_HUE_TOL) & (np.abs(hsv[..., 1] - ref_s) <= FOCUS_SAT_TOL)
        want &= hsv[..., 2] >= FOCUS_MIN_VALUE
        got = focus_mask(view, refs)
        assert got.dtype == bool and want.any() and np.array_equal(got, want)
