import subprocess
import sys


def _run(*args):
    return subprocess.run([sys.executable, "-m", "tools.scenes", *args], capture_output=True, text=True, timeout=120)


def test_snapshot_writes_a_png_per_task_and_variation(tmp_path):
    out = _run("snapshot", "--out", str(tmp_path), "--size", "64", "--tasks", "stack_blocks,plug_in_6dof",
               "--variations", "none,background1", "--robot", "gantry3")
    assert out.returncode == 0, out.stderr
    names = sorted(p.name for p in tmp_path.glob("*.png"))
    # gantry3 cannot do the 6-DOF task: skipped with a message, not a crash
    assert names == ["grid.png", "stack_blocks__background1.png", "stack_blocks__none.png"]
    assert "skip plug_in_6dof" in out.stderr


def test_unknown_names_exit_2(tmp_path):
    assert _run("snapshot", "--out", str(tmp_path), "--tasks", "juggle").returncode == 2
    assert _run("snapshot", "--out", str(tmp_path), "--robot", "r2d2").returncode == 2
