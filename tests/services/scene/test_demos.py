import json

import numpy as np
import pytest
from images import assert_picture

from services.scene.demos import contact_sheet, generate_demos, read_video
from services.scene.trajectory import human_motion, min_jerk


def test_min_jerk_profile():
    s = np.linspace(0, 1, 101)
    p = min_jerk(s)
    assert p[0] == 0 and p[-1] == 1 and np.all(np.diff(p) >= 0)
    assert np.diff(p)[0] < 1e-4 and np.diff(p)[50] > 0.015  # slow at the ends, fast in the middle


@pytest.mark.parametrize("seed", range(6))
def test_human_motion_is_humanlike(seed):
    start, goal = np.array([0.1, -0.05, 0.16]), np.array([0.0, 0.0, 0.065])
    m = human_motion(start, goal, np.random.default_rng(seed))
    assert 60 <= len(m.pos) <= 150
    assert np.all(np.diff(m.progress) >= 0) and m.progress[0] == 0 and m.progress[-1] == 1
    speed = np.linalg.norm(np.diff(m.pos, axis=0), axis=1) * 30
    assert speed.max() < 0.6
    assert np.linalg.norm(m.pos[-1] - goal) < 0.003 and speed[-5:].max() < 0.02  # still at the end
    mid = (m.progress > 0) & (m.progress < 1)
    paused = mid[1:] & (np.diff(m.progress) == 0)
    assert paused.sum() >= 3  # at least one hesitation on the way


@pytest.mark.parametrize("carrier", ["hand", "gripper-tool"])
def test_tiny_demo_video_matches_its_sidecar(tmp_path, carrier):
    paths = generate_demos("stack_blocks", 1, tmp_path, seed=3, carrier=carrier, camera=["main", "side"],
                           size=64, max_frames=150, progress=False)
    assert [p.name for p in paths] == ["demo_000.mp4"]
    side = json.loads((tmp_path / "demo_000.json").read_text())
    frames = read_video(paths[0])
    assert len(frames) == side["n_frames"] == len(side["frames"]) and 60 <= len(frames) <= 150
    assert frames[0].shape == (64, 64, 3)
    assert len(read_video(tmp_path / "demo_000_side.mp4")) == len(frames)
    first, last = side["frames"][0], side["frames"][-1]
    assert first["error_px"] > 40 and last["error_px"] < 3 and last["error_m"] < 0.004
    assert last["progress"] == 1.0
    u0, v0, u1, v1 = side["workspace_box"]["main"]
    for f in side["frames"]:
        u, v = f["object_px"]["main"]
        assert u0 <= u <= u1 and v0 <= v <= v1
    # the video shows motion where the sidecar says the object moved
    diff = np.abs(frames[len(frames) // 2].astype(int) - frames[0]).sum()
    assert diff > 0
    sheet = contact_sheet(paths[0], tmp_path / "sheet.png", n=4, cols=2, tile=32)
    assert_picture(sheet, 2 * 32, 2 * 32)  # four 32 px tiles in two columns, showing the scene


def test_varied_hands_differ_and_fixed_hands_do_not(tmp_path):
    for look in ("fixed", "varied"):
        generate_demos("plug_in", 2, tmp_path / look, seed=0, hand_appearance=look, size=32, progress=False)
    fixed = [json.loads((tmp_path / "fixed" / f"demo_00{i}.json").read_text())["hand"] for i in range(2)]
    varied = [json.loads((tmp_path / "varied" / f"demo_00{i}.json").read_text())["hand"] for i in range(2)]
    assert fixed[0] == fixed[1] and varied[0] != varied[1]


def test_bad_arguments_are_refused(tmp_path):
    with pytest.raises(ValueError, match="carrier"):
        generate_demos("stack_blocks", 1, tmp_path, carrier="robot")
    with pytest.raises(ValueError, match="camera"):
        generate_demos("stack_blocks", 1, tmp_path, camera="top")


def test_lossless_demos_have_no_codec_noise(tmp_path):
    def small_changes(path) -> float:
        f = [x.astype(int) for x in read_video(path)]
        d = np.abs(np.stack([b - a for a, b in zip(f, f[1:], strict=False)]))
        return float(((d > 0) & (d <= 2)).mean())  # codec noise: tiny changes where nothing moved

    kw = dict(seed=2, carrier="gripper-tool", size=96, max_frames=20, progress=False)
    [lossless] = generate_demos("stack_blocks", 1, tmp_path / "ll", codec="lossless", **kw)
    [mp4] = generate_demos("stack_blocks", 1, tmp_path / "mp4", **kw)
    assert lossless.suffix == ".avi" and mp4.suffix == ".mp4"
    side = json.loads(lossless.with_suffix(".json").read_text())
    assert len(read_video(lossless)) == side["n_frames"] and side["videos"]["main"] == lossless.name
    assert small_changes(lossless) < small_changes(mp4) / 3
    with pytest.raises(ValueError, match="codec"):
        generate_demos("stack_blocks", 1, tmp_path, codec="h265")


def test_demos_rendered_in_processes_match_serial_ones(tmp_path):
    kw = dict(seed=4, size=48, max_frames=30, progress=False, codec="lossless", camera=["main", "left"])
    serial = generate_demos("stack_blocks", 3, tmp_path / "serial", **kw)
    pooled = generate_demos("stack_blocks", 3, tmp_path / "pooled", jobs=2, **kw)
    assert [p.name for p in pooled] == [p.name for p in serial] == [f"demo_00{i}.avi" for i in range(3)]
    for a, b in zip(serial, pooled, strict=True):
        for cam in ("", "_left"):
            fa, fb = (read_video(p.with_name(p.stem + cam + ".avi")) for p in (a, b))
            assert len(fa) == len(fb) > 0 and all(np.array_equal(x, y) for x, y in zip(fa, fb, strict=True))
        assert a.with_suffix(".json").read_text() == b.with_suffix(".json").read_text()
    with pytest.raises(ValueError, match="jobs"):
        generate_demos("stack_blocks", 1, tmp_path, jobs=0)
