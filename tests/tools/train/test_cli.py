import json
import subprocess
import sys

import pytest


def test_help_explains_the_options():
    out = subprocess.run([sys.executable, "-m", "tools.train.cli", "--help"], capture_output=True, text=True,
                         check=True).stdout
    for opt in ("--objective", "--no-antisymmetric", "--no-progress", "--no-crop", "--resume", "--time-budget"):
        assert opt in out


@pytest.mark.slow
def test_cli_trains_a_tiny_model(square_demos, tmp_path):
    out = tmp_path / "m.safetensors"
    proc = subprocess.run(
        [sys.executable, "-m", "tools.train.cli", str(square_demos[0].parent), "--task", "square_to_goal", "--out", str(out),
         "--size", "24", "--epochs", "1", "--cache-dir", str(tmp_path / "c"), "--no-progress-bar", "--json",
         "--objective", "paper", "--colour", "gray", "--no-crop"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["epochs"] == 1 and out.exists()
    side = json.loads((tmp_path / "m.safetensors.json").read_text())
    assert side["task"] == "square_to_goal" and side["input"]["colour"] == "gray" and side["input"]["crop"] is None
    assert "diagnostics" in proc.stderr


def test_cli_bad_value_is_reported(tmp_path, square_demos):
    proc = subprocess.run(
        [sys.executable, "-m", "tools.train.cli", str(square_demos[0]), "--out", str(tmp_path / "m"),
         "--size", "4", "--cache-dir", str(tmp_path / "c")],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2 and "size 4" in proc.stderr


def test_the_epochs_help_names_the_trainers_default():
    import argparse

    from tools.train.cli import add_arguments
    from tools.train.trainer import DEFAULT_EPOCHS

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    text = next(a.help for a in parser._actions if "--epochs" in a.option_strings)
    assert f"default {DEFAULT_EPOCHS}," in text and f"{-(-DEFAULT_EPOCHS // 2)} each for two" in text
