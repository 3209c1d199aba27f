"""`eyehand inspect` on a real (tiny, untrained) model: runs, plots, and reports directions."""

import subprocess

from images import assert_picture


def test_inspect_draws_the_direction_sphere(eyehand_cmd, tmp_path, model_file):
    model = model_file
    out = subprocess.run([*eyehand_cmd, "inspect", str(model), "--directions", "8", "--out", str(tmp_path / "s.png")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "best direction" in out.stdout
    assert_picture(tmp_path / "s.png", 600, 550, min_colours=64)  # the 6 x 5.5 in sphere at 110 dpi, drawn
    bad = subprocess.run([*eyehand_cmd, "inspect", str(tmp_path / "none.safetensors")], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "does not exist" in bad.stderr
