"""`eyehand demo` end to end on a tiny setting: demos, training, four services, both controllers, report
(its defaults: bare-hand demos, object-centred input, two cameras, so one task function per camera)."""

import json
import subprocess

import pytest


@pytest.mark.slow
def test_demo_runs_the_whole_pipeline(eyehand_cmd, tmp_path):
    out = subprocess.run([*eyehand_cmd, "demo", "--demos", "3", "--trials", "1", "--train-budget", "20", "--max-steps", "5",
                          "--cache-dir", str(tmp_path / "cache"), "--out", str(tmp_path / "runs")],
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "| learned |" in out.stdout and "| engineered |" in out.stdout
    [report] = list((tmp_path / "runs").glob("*/report.md"))
    summary = json.loads(report.with_name("summary.json").read_text())
    assert {t["controller"] for t in summary["trials"]} == {"learned", "engineered"}
    meta = summary["meta"]  # the defaults: bare hand, object-centred input, cameras main and left
    assert meta["cameras"] == ["main", "left"] and "left=" in meta["model"] and meta["carrier"] == "hand"
    assert meta["focus"] == "auto" and meta["erase"] == 2
    assert all(t["pixel_error"] is not None and t["j0_moves"] > 0 for t in summary["trials"])
    assert meta["max_steps"] == 5 and all(t["steps"] <= 5 for t in summary["trials"] if t["controller"] == "learned")
    assert report.with_name("execution_curves.png").stat().st_size > 1000
