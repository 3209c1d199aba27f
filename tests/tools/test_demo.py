"""`eyehand demo` end to end on a tiny setting: demos, training, four services, both controllers, report
(its defaults: bare-hand demos, object-centred input, two cameras, so one task function per camera),
through the same artifacts -> runner -> report path as `eyehand eval`."""

import json
import subprocess

import pytest
from images import assert_picture

from schemas.tasks import judge


@pytest.mark.slow
def test_demo_runs_the_whole_pipeline(eyehand_cmd, tmp_path):
    cache = tmp_path / "cache"
    out = subprocess.run([*eyehand_cmd, "demo", "--demos", "3", "--trials", "1", "--train-budget", "20", "--max-steps", "5",
                          "--cache-dir", str(cache), "--out", str(tmp_path / "runs"), "--no-progress"],
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "| learned |" in out.stdout and "| engineered |" in out.stdout
    [report] = list((tmp_path / "runs").glob("*/report.md"))
    res = json.loads(report.with_name("results.json").read_text())
    rows = res["plan"]["rows"]
    assert sorted(r["controller"] for r in rows.values()) == ["engineered", "learned"]
    assert {rows[t["row"]]["controller"] for t in res["trials"]} == {"learned", "engineered"}
    s = res["settings"]  # the defaults: bare hand, object-centred input, cameras main and left
    assert s["cameras"] == ["main", "left"] and s["carrier"] == "hand" and s["focus"] == "auto" and s["erase"] == 2
    [learned] = [r for r in rows.values() if r["controller"] == "learned"]
    assert [m["camera"] for m in learned["models"]] == ["main", "left"] and learned["models"][0]["demos"]["carrier"] == "hand"
    assert all(m["train"]["focus"] == "auto" and m["train"]["erase"] == 2 for m in learned["models"])
    # the models are cached by eval's keys, which include the training code's hash
    for k in learned["model_keys"]:
        [model] = list(cache.glob(f"models/{k}-*/model.safetensors"))
        assert model.parent.name == f"{k}-{res['code']['train_code']}"
    for t in res["trials"]:
        assert t["ok"] and t["pixel_error"] is not None and t["j0_moves"] > 0, t
        assert {k: t[k] for k in ("success_px", "success_3d", "success_3d_2cm")} == judge(t["pixel_error"], t["error_3d_m"])
    assert s["max_steps"] == 5 and all(t["steps"] <= 5 for t in res["trials"] if rows[t["row"]]["controller"] == "learned")
    for ref in [line.split("](", 1)[1].split(")", 1)[0] for line in report.read_text().splitlines() if "](" in line]:
        assert (report.parent / ref).is_file(), ref  # every figure the report shows is there
    # the demo table, the details and the field check of the learned row (beside its success)
    assert (report.parent / "report.html").read_text().count("<table>") == 3
    assert set(res["fields"]) == {k for k, r in rows.items() if r["controller"] == "learned"}
    assert "Field check against the closed loop" in report.read_text()
    assert res["reused_rows"] == 0
    for png in (report.parent / "figures").glob("exec_*.png"):  # execution curves drawn, not a blank canvas
        assert_picture(png, 300, 100)
    assert len(list((report.parent / "figures").glob("exec_*.png"))) == 2


@pytest.mark.slow
def test_a_second_demo_runs_its_trials_again(eyehand_cmd, tmp_path):
    """Demos and models come from the cache; the trials do not (the demo shows the loop each time)."""
    cache = tmp_path / "cache"
    args = [*eyehand_cmd, "demo", "--demos", "2", "--trials", "1", "--train-budget", "10", "--max-steps", "3",
            "--cache-dir", str(cache), "--out", str(tmp_path / "runs"), "--no-progress"]
    for _ in range(2):
        out = subprocess.run(args, capture_output=True, text=True, timeout=900)
        assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    runs = sorted((tmp_path / "runs").glob("*/results.json"))
    assert len(runs) == 2
    second = json.loads(runs[-1].read_text())
    assert second["reused_rows"] == 0 and all(t["wall_s"] > 0 and t["moves"] > 0 for t in second["trials"])

