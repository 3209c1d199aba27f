"""`eyehand train` in a child of the fork server (tools.processes.run_cli_forked), as `eyehand eval`
trains its models: the same model as a fresh process trains, its own exit code, log and timeout."""

import subprocess

import pytest
from safetensors.torch import load_file

from tools.processes import run_cli, run_cli_forked


def _train_args(demos, out):
    return ["train", *map(str, demos), "--out", str(out), "--epochs", "1", "--size", "32",
            "--holdout", "0", "--no-probe", "--no-field", "--no-progress-bar", "--threads", "1"]


def test_a_forked_training_is_the_fresh_process_training_bit_for_bit(square_demos, tmp_path):
    demos = square_demos[:3]
    fresh, forked = tmp_path / "fresh" / "m.safetensors", tmp_path / "forked" / "m.safetensors"
    assert run_cli(_train_args(demos, fresh), tmp_path / "fresh.log", 300) == 0
    assert run_cli_forked(_train_args(demos, forked), tmp_path / "forked.log", 300) == 0
    a, b = load_file(fresh), load_file(forked)
    assert a.keys() == b.keys() and all((a[k] == b[k]).all() for k in a)
    assert "done: 1 epochs" in (tmp_path / "forked.log").read_text()  # the child's output went to its log


def test_a_forked_command_keeps_its_exit_code_and_error(tmp_path):
    log = tmp_path / "bad.log"
    assert run_cli_forked(["train", "--out", str(tmp_path / "m.safetensors"), "--no-such-option"], log, 60) == 2
    assert "--no-such-option" in log.read_text()


def test_a_forked_command_past_its_timeout_is_killed(square_demos, tmp_path):
    demos = square_demos
    args = [*_train_args(demos, tmp_path / "m.safetensors"), "--epochs", "500"]
    with pytest.raises(subprocess.TimeoutExpired):
        run_cli_forked(args, tmp_path / "slow.log", 3)
    assert not (tmp_path / "m.safetensors").exists()
