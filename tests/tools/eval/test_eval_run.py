"""`eyehand eval` on a tiny run through the real services: an engineered row and a learned row (the
recipe: bare-hand demos, cameras main and left, one tiny model per camera trained on 2 short demos
with train's defaults), 2 trials each; the report agrees with results.json."""

import json
import re
import subprocess

import pytest

from schemas.tasks import SUCCESS_3D_M, SUCCESS_PX

TINY = ["--tables", "I", "--tasks", "stack_blocks", "--methods", "hand,engineered", "--trials", "2", "--demos", "2",
        "--extra-demos", "0", "--epochs", "1", "--max-frames", "20", "--max-steps", "3", "--jobs", "2", "--no-progress"]


def table_rows(md: str, title: str) -> dict[str, dict[str, str]]:
    """The rows of a report table by their first cell, each as {column header: cell}."""
    part = md.split(f"## {title}", 1)[1].split("\n## ", 1)[0]
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in part.splitlines() if line.startswith("| ")]
    header = rows[0]
    return {r[0]: dict(zip(header, r, strict=True)) for r in rows[1:]}


@pytest.mark.slow
def test_tiny_eval_writes_a_consistent_report(eyehand_cmd, tmp_path):
    out, cache = tmp_path / "rep", tmp_path / "cache"
    cmd = [*eyehand_cmd, "eval", *TINY, "--out", str(out), "--cache-dir", str(cache)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    trials = res["trials"]
    assert len(trials) == 4 and {t["seed"] for t in trials} == {0, 1}
    for t in trials:
        assert t["ok"], t  # both servos ran to a normal end through the services
        assert t["moves"] > 0 and t["pixel_error"] is not None and t["error_3d_m"] is not None
        assert t["start_pixel_error"] > 20  # seeded starts are away from the goal
        assert t["success_px"] == (t["pixel_error"] < SUCCESS_PX) and t["success_3d"] == (t["error_3d_m"] < SUCCESS_3D_M)
        assert len(t["curve"]) == t["moves"] and all(p["pixel_error"] is not None for p in t["curve"])
    rows = res["plan"]["rows"]
    learned = [k for k, r in rows.items() if r["controller"] == "learned"]
    assert len(learned) == 1 and res["models"][rows[learned[0]]["model_keys"][0]]["train_time_s"] > 0
    assert [m["camera"] for m in rows[learned[0]]["models"]] == ["main", "left"]
    eng = [t for t in trials if rows[t["row"]]["controller"] == "engineered"]
    assert all(t["j0_moves"] > 0 and t["j0_time_s"] > 0 for t in eng)

    md = (out / "report.md").read_text()
    table = table_rows(md, "Table I")
    assert set(table) == {"stack_blocks: hand", "stack_blocks: engineered"}
    for e in res["plan"]["tables"]["I"]:
        mine = [t for t in trials if t["row"] == e["row"]]
        cells = table[e["label"]]
        assert cells["success px<20"] == f"{sum(t['success_px'] for t in mine)}/2"
        assert cells["3D<1cm"] == f"{sum(t['success_3d'] for t in mine)}/2"
        assert cells["paper: successes"] == "7/10"  # the paper's stack_blocks successes beside ours
    details = table_rows(md, "Details per row")
    assert sorted(details) == sorted(r["label"] for r in rows.values())  # every row once, with how its trials ended
    for ref in re.findall(r"\]\(([^)]+)\)", md):  # every figure the report shows is there
        assert (out / ref).is_file(), ref
    assert "## Targets" in md and "stack_blocks, hand, 2 demos, 2 cameras" in md  # the recipe's target, on Table I

    # --compare reads the run back: one line per entry, the counts the report gave
    done = subprocess.run([*eyehand_cmd, "eval", "--compare", f"tiny={out}"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = {ln.split(" | ")[1]: ln for ln in done.stdout.splitlines() if ln.startswith("| tiny |") or ln.startswith("|  |")}
    for e in res["plan"]["tables"]["I"]:
        mine = [t for t in trials if t["row"] == e["row"]]
        assert f"| {sum(t['success_3d'] for t in mine)}/2 | {sum(t['success_px'] for t in mine)}/2 |" in lines[e["label"]]
    bad = subprocess.run([*eyehand_cmd, "eval", "--compare", str(tmp_path / "nothing")], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and "results.json does not exist" in bad.stderr
    # Table I, the details and the field check of the learned row (beside its success)
    assert "took" in md and (out / "report.html").read_text().count("<table>") == 3
    assert set(res["fields"]) == set(learned) and "Field check against the closed loop" in md
    examples = [t for t in trials if t["frames"]]
    assert examples and all((out / p).is_file() for t in examples for p in t["frames"].values())

    again = subprocess.run([*eyehand_cmd, "eval", "--report-only", "--out", str(out)], capture_output=True, text=True,
                           timeout=60)
    assert again.returncode == 0, again.stderr
    assert (out / "report.md").read_text() == md
    assert res["reused_rows"] == 0 and res["reused_models"] == 0 and res["reused_demo_sets"] == 0
    assert "from an empty cache: every demo set and model made in this run" in md

    # run again on the same cache: both rows come from the first run (an interrupted run resumes so),
    # their trials and thumbnails as they were; --rerun runs them anew
    out2 = tmp_path / "rep2"
    resumed = subprocess.run([*eyehand_cmd, "eval", *TINY, "--out", str(out2), "--cache-dir", str(cache)],
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    res2 = json.loads((out2 / "results.json").read_text())
    assert res2["reused_rows"] == 2 and res2["trials"] == trials
    assert all((out2 / p).is_file() for t in res2["trials"] for p in t["frames"].values())
    md2 = (out2 / "report.md").read_text()
    assert "2 rows taken as an earlier run of the same code finished them" in md2
    assert res2["reused_models"] == len(res2["models"]) and "**not from an empty cache**" in md2
    fresh = subprocess.run([*eyehand_cmd, "eval", *TINY, "--out", str(out2), "--cache-dir", str(cache), "--rerun"],
                           capture_output=True, text=True, timeout=300)
    assert fresh.returncode == 0, fresh.stderr[-3000:]
    res3 = json.loads((out2 / "results.json").read_text())
    assert res3["reused_rows"] == 0 and [t["seed"] for t in res3["trials"]] == [t["seed"] for t in trials]


def test_dry_run_prints_the_plan_and_an_estimate(eyehand_cmd, tmp_path):
    done = subprocess.run([*eyehand_cmd, "eval", "--dry-run", "--cache-dir", str(tmp_path)], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert re.search(r"plan: \d+ rows x 10 trials = \d+ trials, \d+ models", done.stderr)
    assert "estimate" in done.stderr and "ablation" in done.stdout and "plug_in_6dof: paper" in done.stdout


def test_bad_table_is_refused_with_its_name(eyehand_cmd, tmp_path):
    done = subprocess.run([*eyehand_cmd, "eval", "--tables", "IV", "--dry-run"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "IV" in done.stderr
