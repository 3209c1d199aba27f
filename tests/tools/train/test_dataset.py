import json
import os

import cv2
import numpy as np
import pytest

from services.reward.preprocess import PreprocessSettings
from tools.train.dataset import (
    DemoError,
    cache_file,
    find_demos,
    load_cached,
    load_demo,
    parse_colour,
    resolve_crop,
    resolve_erase,
    resolve_focus,
    resolve_task,
)


def test_find_demos_expands_folders_and_sorts(square_demos):
    found = find_demos([square_demos[0].parent])
    assert [p.name for p in found] == [f"demo_{i:03d}.mp4" for i in range(6)]
    assert find_demos([square_demos[1], square_demos[1]]) == [square_demos[1]]
    with pytest.raises(DemoError, match="does not exist"):
        find_demos(["/nonexistent/demo.mp4"])


def test_video_demo_reads_frames_progress_and_crop(square_demos, tmp_path):
    pre = PreprocessSettings(size=16, crop=resolve_crop(square_demos, True, None))
    assert pre.crop == (8, 8, 56, 56)
    demo = load_demo(square_demos[0], pre, tmp_path)
    assert demo.frames.shape == (30, 3, 16, 16) and demo.has_truth
    assert demo.progress[0] == pytest.approx(0.0, abs=0.05) and demo.progress[-1] > 0.9
    assert demo.source_size == (64, 64)
    assert resolve_crop(square_demos, False, None) is None


def test_cache_is_reused_and_keyed_by_settings(square_demos, tmp_path):
    pre = PreprocessSettings(size=16)
    first = load_demo(square_demos[1], pre, tmp_path)
    entry = cache_file(tmp_path, first.sha256, pre)
    assert entry.exists()
    stamp = entry.stat().st_mtime_ns
    again = load_demo(square_demos[1], pre, tmp_path)
    assert np.array_equal(again.frames, first.frames) and entry.stat().st_mtime_ns == stamp
    # the gap does not change frames: same entry; the size does: a new entry
    assert cache_file(tmp_path, first.sha256, pre.model_copy(update={"gap": 4})) == entry
    other = PreprocessSettings(size=24)
    load_demo(square_demos[1], other, tmp_path)
    assert cache_file(tmp_path, first.sha256, other).exists() and len(list(tmp_path.glob("*.npz"))) == 2
    # a demo known only by hash comes back from the cache
    gone = load_cached(first.sha256, pre, tmp_path, "demo_001", "/moved/away.mp4")
    assert gone is not None and np.array_equal(gone.frames, first.frames)


def test_frame_folder_demo_without_sidecar(tmp_path):
    folder = tmp_path / "webcam_take"
    folder.mkdir()
    for i in range(5):
        img = np.zeros((40, 50, 3), np.uint8)
        img[:, i * 8 : i * 8 + 8] = 255
        cv2.imwrite(str(folder / f"{i:04d}.png"), img)
    assert find_demos([folder]) == [folder]
    demo = load_demo(folder, PreprocessSettings(size=16), None)
    assert len(demo) == 5 and not demo.has_truth
    assert demo.progress.tolist() == pytest.approx([0, 0.25, 0.5, 0.75, 1.0])


def test_disagreeing_crops_are_an_error(square_demos, tmp_path):
    a, b = tmp_path / "a.mp4", tmp_path / "b.mp4"
    for src, dst, crop in ((square_demos[0], a, [0, 0, 10, 10]), (square_demos[1], b, [0, 0, 20, 20])):
        os.symlink(src, dst)
        dst.with_suffix(".json").write_text(json.dumps({"crop": crop}))
    with pytest.raises(DemoError, match="disagree"):
        resolve_crop([a, b], True, None)
    assert resolve_crop([a, b], True, (1, 2, 3, 4)) == (1, 2, 3, 4)


def test_task_comes_from_the_sidecars_unless_given(square_demos, tmp_path):
    """A plug_in model once said stack_blocks (train's old default), so its field check and trials ran the
    wrong scene: the sidecars' task is the default, and a --task they contradict is an error."""
    a, b = tmp_path / "a.mp4", tmp_path / "b.mp4"
    for src, dst in ((square_demos[0], a), (square_demos[1], b)):
        os.symlink(src, dst)
    notes = []
    assert resolve_task([a, b], None, notes) == "stack_blocks" and "no demo sidecar" in notes[-1]
    assert resolve_task([a, b], "plug_in", notes) == "plug_in"  # a webcam's videos: the user names it
    for p in (a, b):
        p.with_suffix(".json").write_text(json.dumps({"task": "plug_in"}))
    assert resolve_task([a, b], None, notes) == "plug_in"
    with pytest.raises(DemoError, match="--task stack_blocks but the demo sidecars name"):
        resolve_task([a, b], "stack_blocks", notes)
    b.with_suffix(".json").write_text(json.dumps({"task": "screw_driver"}))
    with pytest.raises(DemoError, match="different tasks"):
        resolve_task([a, b], None, notes)


def test_focus_colours_from_sidecars_or_given(square_demos, tmp_path):
    a, b = tmp_path / "a.mp4", tmp_path / "b.mp4"
    for src, dst in ((square_demos[0], a), (square_demos[1], b)):
        os.symlink(src, dst)
        dst.with_suffix(".json").write_text(json.dumps({"object_rgb": [0.85, 0.12, 0.1], "target_rgb": [0.9, 0.9, 0.88]}))
    notes = []
    assert resolve_focus([a, b], "auto", notes) == ((0.85, 0.12, 0.1),)
    assert "too pale" in notes[0]
    assert resolve_focus([a, b], "off", notes) == ()
    assert resolve_focus([a], "#ff0000, #0000ff", notes) == ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    b.with_suffix(".json").write_text(json.dumps({"object_rgb": [0.1, 0.8, 0.1], "target_rgb": [0.1, 0.1, 0.8]}))
    with pytest.raises(DemoError, match="same object_rgb"):
        resolve_focus([a, b], "auto", notes)
    with pytest.raises(DemoError, match="#rrggbb"):
        parse_colour("red")


def test_default_focus_and_erase_follow_the_demos(square_demos, tmp_path):
    """Default (None): object-centred only where the sidecars name two saturated colours; occluders
    only for object-centred bare-hand demos; videos without sidecars (a webcam's) get whole frames."""
    a, b = tmp_path / "a.mp4", tmp_path / "b.mp4"
    for src, dst in ((square_demos[0], a), (square_demos[1], b)):
        os.symlink(src, dst)
    notes = []
    assert resolve_focus([a, b], None, notes) == () and "focus: off" in notes[-1]
    assert resolve_erase([a, b], None, False, notes) == 0
    for p in (a, b):
        p.with_suffix(".json").write_text(json.dumps({"object_rgb": [0.85, 0.12, 0.1], "target_rgb": [0.12, 0.32, 0.85],
                                                      "carrier": "hand"}))
    assert resolve_focus([a, b], None, notes) == ((0.85, 0.12, 0.1), (0.12, 0.32, 0.85))
    assert resolve_erase([a, b], None, True, notes) == 2
    assert resolve_erase([a, b], None, False, notes, hidden=True) == 4  # the robot's gray arm covers more
    assert resolve_erase([a, b], None, False, notes) == 0  # whole frames: occluders not measured there
    assert resolve_erase([a, b], 0, True, notes) == 0  # given wins
    b.with_suffix(".json").write_text(json.dumps({"object_rgb": [0.85, 0.12, 0.1], "target_rgb": [0.12, 0.32, 0.85],
                                                  "carrier": "gripper-tool"}))
    assert resolve_erase([a, b], None, True, notes) == 0
    for p in (a, b):  # a pale target: focus would hide it, so the default stays off (explicit auto keeps the object)
        p.with_suffix(".json").write_text(json.dumps({"object_rgb": [0.85, 0.12, 0.1], "target_rgb": [0.9, 0.9, 0.88]}))
    assert resolve_focus([a, b], None, notes) == () and "focus: off" in notes[-1]


def test_too_short_demo(tmp_path):
    path = tmp_path / "one.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 32))
    w.write(np.zeros((32, 32, 3), np.uint8))
    w.release()
    with pytest.raises(DemoError, match="at least 2"):
        load_demo(path, PreprocessSettings(size=16), None)


def test_scene_generator_sidecar_shape(square_demos, tmp_path):
    """The scene generator's sidecar: per-camera workspace boxes, per-frame records, side videos."""
    main, side = tmp_path / "demo_000.mp4", tmp_path / "demo_000_side.mp4"
    os.symlink(square_demos[0], main)
    os.symlink(square_demos[1], side)
    frames = [{"frame": k, "progress": k / 29} for k in range(30)]
    (tmp_path / "demo_000.json").write_text(json.dumps({
        "cameras": ["main", "side"], "videos": {"main": main.name, "side": side.name},
        "workspace_box": {"main": [4, 4, 60, 60], "side": [0, 0, 32, 32]}, "frames": frames,
    }))
    assert find_demos([tmp_path]) == [main]  # the side view is not a demo of its own
    assert resolve_crop([main], True, None) == (4, 4, 60, 60)
    assert resolve_crop([side], True, None) == (0, 0, 32, 32)
    demo = load_demo(main, PreprocessSettings(size=16, crop=(4, 4, 60, 60)), None)
    assert demo.has_truth and demo.progress[-1] == pytest.approx(1.0)


def test_carrier_hidden_demos_turn_focus_off_and_a_mix_is_refused(square_demos, tmp_path):
    from tools.train.dataset import object_colour, resolve_carrier_hidden

    a, b = tmp_path / "a.mp4", tmp_path / "b.mp4"
    side = {"object_rgb": [0.95, 0.72, 0.08], "target_rgb": [0.12, 0.32, 0.85], "carrier": "hand", "carrier_hidden": True}
    for src, dst in ((square_demos[0], a), (square_demos[1], b)):
        os.symlink(src, dst)
        dst.with_suffix(".json").write_text(json.dumps(side))
    notes = []
    assert resolve_carrier_hidden([a, b]) is True
    assert resolve_focus([a, b], None, notes, resolve_carrier_hidden([a, b])) == () and "hide their carrier" in notes[-1]
    assert resolve_focus([a, b], "auto", notes) != ()  # asked for: object-centred as well
    assert object_colour([a, b]) == (0.95, 0.72, 0.08)
    b.with_suffix(".json").write_text(json.dumps({**side, "carrier_hidden": False}))
    with pytest.raises(DemoError, match="hide their carrier and some do not"):
        resolve_carrier_hidden([a, b])
    assert resolve_carrier_hidden([b]) is False
    b.with_suffix(".json").write_text(json.dumps({**side, "object_rgb": [0.9, 0.9, 0.88]}))
    assert object_colour([b]) is None  # too pale to pick out by hue: no goal peak by colour


def test_goal_reach_defaults_further_out_for_carrier_hidden_demos():
    from tools.train.dataset import GOAL_REACH, HIDDEN_GOAL_REACH, resolve_goal_reach

    notes: list[str] = []
    assert resolve_goal_reach(None, False, notes) == GOAL_REACH and not notes
    assert resolve_goal_reach(None, True, notes) == HIDDEN_GOAL_REACH > GOAL_REACH and "carrier-hidden" in notes[-1]
    assert resolve_goal_reach(0.2, True, notes) == 0.2  # as given
