import json
import subprocess
import sys

from images import assert_picture


def _run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "tools.demos", *args], capture_output=True, text=True, timeout=120)


def test_help_explains_both_actions():
    out = _run("--help")
    assert out.returncode == 0 and "generate" in out.stdout and "sheet" in out.stdout
    gen = _run("generate", "--help")
    assert gen.returncode == 0 and "--carrier" in gen.stdout and "--hand-appearance" in gen.stdout


def test_generate_then_sheet(tmp_path):
    out = _run("generate", "--task", "screw_driver", "--count", "1", "--out", str(tmp_path), "--size", "48",
               "--carrier", "gripper-tool", "--hand-appearance", "fixed")
    assert out.returncode == 0, out.stderr
    side = json.loads((tmp_path / "demo_000.json").read_text())
    assert side["task"] == "screw_driver" and side["carrier"] == "gripper-tool" and side["size"] == 48
    sheet = _run("sheet", str(tmp_path / "demo_000.mp4"), "--out", str(tmp_path / "s.png"))
    assert sheet.returncode == 0, sheet.stderr
    assert_picture(tmp_path / "s.png", 48, 48)  # tiles of the 48 px demo, not a blank canvas


def test_bad_input_exits_2(tmp_path):
    assert _run("sheet", str(tmp_path / "missing.mp4")).returncode == 2
    assert _run("generate", "--task", "stack_blocks", "--count", "0", "--out", str(tmp_path)).returncode == 2
    assert _run("generate", "--task", "juggle", "--out", str(tmp_path)).returncode == 2  # argparse choices
