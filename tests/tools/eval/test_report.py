"""Report arithmetic on hand-made trial records: success counts, the paper's 'mean error' over
successes, and the failure kinds the report names."""

from schemas.tasks import judge
from tools.eval.stats import failure_kinds, row_stats, servo_cost


def trial(px, cm, reason="converged", ok=True, steps=10):
    m = None if cm is None else cm / 100
    return {"pixel_error": px, "error_3d_m": m, **judge(px, m), "stop_reason": reason,
            "ok": ok, "steps": steps, "j0_time_s": 6.0, "wall_s": 3.0, "moves": steps + 6, "j0_moves": 4}


def test_row_stats_counts_and_means():
    st = row_stats([trial(4.0, 0.5), trial(8.0, 1.5), trial(50.0, 9.0, "no_progress"), trial(None, None, "timeout", False)])
    assert (st.n, st.px, st.cm1, st.cm2, st.errors) == (4, 2, 1, 2, 1)
    assert st.px_ok_mean == 6.0 and st.px_ok_std == 2.0  # over pixel successes only, as the paper
    assert abs(st.px_mean - 62 / 3) < 1e-9 and st.stop_reasons == {"converged": 2, "no_progress": 1, "timeout": 1}


def test_failure_kinds_say_what_limited_the_row():
    kinds = failure_kinds([trial(4.0, 0.5), trial(8.0, 12.0), trial(60.0, 9.0, "features_lost"),
                           trial(60.0, 9.0, "max_steps"), trial(None, None, "service_error", False)])
    assert kinds == {"depth: within 20 px but not within 1 cm": 1, "blobs lost (occlusion or out of view)": 1,
                     "out of steps": 1, "error (service_error)": 1}


def test_servo_cost_counts_moves_of_successes_and_false_convergence():
    trials = [trial(4.0, 0.5, steps=10), trial(8.0, 1.5, steps=30), trial(45.0, 5.0, "converged", steps=2),
              trial(60.0, 9.0, "max_steps", steps=60)]
    trials[1]["j0_time_s"] = 2.0
    moves, probes, j0, conv = servo_cost(trials)
    assert moves == "26"  # median of the successes' 16 and 36 moves, failures left out
    assert (probes, j0) == ("4", "6.0") and conv == "3/4 (1 false)"  # the 45 px `converged` is a false claim


def test_field_blocks_set_each_rows_field_beside_its_success(tmp_path):
    from tools.eval.report import field_blocks

    ok = [dict(trial(4.0, 0.5), row="a") for _ in range(3)]
    bad = [dict(trial(60.0, 9.0, "no_progress"), row="b") for _ in range(3)]
    results = {"trials": ok + bad, "plan": {"rows": {"a": {"label": "row a"}, "b": {"label": "row b"}}},
               "fields": {"a": {"max_offset_cm": 0.0, "above_goal_share": 0.0, "toward_share": 0.9},
                          "b": {"max_offset_cm": 6.4, "above_goal_share": 0.03, "toward_share": None}}}
    figs = tmp_path / "figures"
    figs.mkdir()
    blocks = field_blocks(results, figs, tmp_path)
    table = next(b.table for b in blocks if b.kind == "table")
    assert table.rows == [["row a", "0.0", "0.0%", "0.90", "3/3", "3/3"], ["row b", "6.4", "3.0%", "-", "0/3", "0/3"]]
    png = figs / "field_vs_loop.png"
    import cv2

    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 200 and img.std() > 5  # a drawn plot, not a blank image
    assert field_blocks({"trials": [], "plan": {"rows": {}}}, figs, tmp_path) == []


def test_draw_stats_over_draws_leave_out_draws_without_trials():
    from tools.eval.stats import draw_stats

    draws = [row_stats([trial(4.0, 1.5)] * 3 + [trial(50.0, 5.0)]), row_stats([trial(4.0, 5.0)] * 1 + [trial(50.0, 1.5)] * 3),
             row_stats([])]
    ds = draw_stats(draws)
    assert (ds.draws, ds.n, ds.px_mean, ds.px_std, ds.px_worst) == (2, 4, 2.0, 1.0, 1)
    assert (ds.cm2_mean, ds.cm2_std, ds.cm2_worst) == (3.0, 0.0, 3)
    assert draw_stats([row_stats([])]) is None


def synthetic_results(successes: dict[str, tuple[int, int]], **settings) -> dict:
    """results.json of a real plan whose rows (by table label) end with (pixel, 2 cm) successes of 10."""
    from tools.eval.pipeline import plan_json
    from tools.eval.plan import PlanSettings, build_plan

    s = PlanSettings(**{**dict(tables=("I", "II", "III"), tasks=("plug_in", "stack_blocks"),
                               variations=("change_target1",), methods=("hand", "engineered"), extra_demos=None),
                        **settings})
    plan = plan_json(build_plan(s))
    rows = {e["label"]: e["row"] for es in plan["tables"].values() for e in es}
    trials = []
    for label, (px, cm2) in successes.items():
        trials += [dict(trial(4.0 if i < px else 50.0, 1.5 if i < cm2 else 5.0), row=rows[label], moves=8)
                   for i in range(10)]
    return {"plan": plan, "trials": trials, "models": {}, "settings": s.model_dump(mode="json")}


# stack_blocks 11 demos: 2 cm successes 9, 7, 8 over the draws (mean 8: met); plug_in 11 demos: pixel
# successes 6, 7, 5 (mean 6 of the 7 needed); plug_in grows with the count, stack_blocks falls
RUN = {"stack_blocks: hand, 11 demos, draw 0": (9, 9), "stack_blocks: hand, 11 demos, draw 1": (8, 7),
       "stack_blocks: hand, 11 demos, draw 2": (8, 8),
       "stack_blocks: hand, 5 demos, draw 0": (9, 9), "stack_blocks: hand, 5 demos, draw 1": (9, 9),
       "stack_blocks: hand, 5 demos, draw 2": (9, 9),
       "plug_in: hand, 11 demos, draw 0": (6, 2), "plug_in: hand, 11 demos, draw 1": (7, 2),
       "plug_in: hand, 11 demos, draw 2": (5, 2),
       "plug_in: hand, 1 demos, draw 0": (1, 0), "plug_in: hand, 1 demos, draw 1": (0, 0),
       "plug_in: hand, 1 demos, draw 2": (2, 0),
       "change_target1: hand": (6, 3), "change_target1: engineered": (2, 2)}


def test_table_iii_summary_is_mean_std_and_worst_over_draws():
    from tools.eval.report import build_tables

    tables = {t.key: t for t in build_tables(synthetic_results(RUN))}
    assert list(tables)[list(tables).index("III") + 1] == "III-draws"  # beside the per-row table
    summary = {r[0]: dict(zip(tables["III-draws"].header, r, strict=True)) for r in tables["III-draws"].rows}
    stack = summary["stack_blocks: hand, 11 demos"]
    assert (stack["draws"], stack["3D<2cm"], stack["worst draw 3D<2cm"]) == ("3", "8.0±0.8/10", "7/10")
    assert (stack["success px<20"], stack["worst draw px<20"], stack["paper: successes"]) == ("8.3±0.5/10", "8/10", "")
    plug = summary["plug_in: hand, 11 demos"]
    assert (plug["success px<20"], plug["worst draw px<20"], plug["paper: successes"]) == ("6.0±0.8/10", "5/10", "6/10")
    assert summary["plug_in: hand, 1 demos"]["paper: successes"] == "1/10"
    assert summary["stack_blocks: hand, 1 demos"]["draws"] == "-"  # not run: no numbers, not zeros
    per_row = {r[0]: r for r in tables["III"].rows}
    assert per_row["plug_in: hand, 5 demos, draw 1"][-2] == "2/10"  # the paper's count beside each plug_in draw
    assert per_row["stack_blocks: hand, 5 demos, draw 1"][-2] == ""


def test_targets_state_the_measured_number_and_met_or_not():
    from tools.eval.report import misses, targets

    results = synthetic_results(RUN)
    lines = targets(results)
    assert ("- stack_blocks, hand, 11 demos, 2 cameras: 8.0/10 within 2 cm (mean over 3 Table III draws; "
            "target at least 8/10): met") in lines
    assert ("- plug_in, hand, 11 demos, 2 cameras: 6.0/10 within 20 px (mean over 3 Table III draws; "
            "target at least 7/10): not met") in lines
    assert "- Table II change_target1 (hand): 6/10 within 20 px (paper 5/10), 3/10 within 2 cm: met" in lines
    grow = {line.split(":")[0]: line for line in lines if line.startswith("- Table III")}
    assert grow["- Table III plug_in"].endswith(": met") and "1 demos 1.0/10, 11 demos 6.0/10" in grow["- Table III plug_in"]
    # stack_blocks: 9 within 2 cm with 5 demos, 8 with 11 (its 1-demo rows were not run: left out)
    assert grow["- Table III stack_blocks"].endswith("not met")
    assert misses(results) == ["- plug_in, hand, 11 demos, 2 cameras: 1.0 of 10 trials short",
                               "- Table III stack_blocks: successes grow with the demo count: falls by 1.0 from 5 to 11 demos"]


def test_targets_of_a_partial_run_skip_what_it_did_not_run():
    from tools.eval.report import misses, targets

    # Table I only: the recipe targets read Table I's row; plug_in was planned but not run
    results = synthetic_results({"stack_blocks: hand": (9, 7)}, tables=("I",))
    assert targets(results) == ["- stack_blocks, hand, 11 demos, 2 cameras: 7.0/10 within 2 cm (Table I; target at "
                                "least 8/10): not met"]
    assert misses(results) == ["- stack_blocks, hand, 11 demos, 2 cameras: 1.0 of 10 trials short"]
    assert targets(synthetic_results({}, tables=("I",))) == []


def test_intro_names_the_machine_and_warns_first_about_local_changes():
    from tools.eval.pipeline import machine
    from tools.eval.report import eval_intro

    results = synthetic_results({"stack_blocks: hand": (9, 7)}, tables=("I",))
    results["machine"] = machine(2)
    results["code"] = {"commit": "0123456789abcdef", "local_changes": False, "scene_code": "s", "train_code": "t"}
    clean = eval_intro(results)
    assert results["machine"]["system"] in clean[0] and "2 CPU cores" in clean[0]
    assert not any("Warning" in p for p in clean) and "commit 0123456789 (" in clean[-1]
    results["code"]["local_changes"] = True
    dirty = eval_intro(results)
    assert dirty[0].startswith("**Warning: made from a tree with local changes to commit 0123456789")
    assert "with local changes" in dirty[-1]


def test_probe_split_is_the_mean_per_trial_by_purpose():
    from tools.eval.stats import probe_split

    trials = [dict(trial(4.0, 0.5), probe_kinds={"j0": 4, "reprobe": 8}), dict(trial(4.0, 0.5), probe_kinds={"j0": 4, "check": 9})]
    assert probe_split(trials) == "j0 4.0, reprobe 4.0, check 4.5"
    assert probe_split([trial(4.0, 0.5)]) == "-"  # trials from before the controller reported them


def test_compare_gives_each_entry_and_each_runs_mean_and_worst():
    from tools.eval.compare import compare

    a = synthetic_results({"stack_blocks: hand, 11 demos, draw 0": (9, 9), "stack_blocks: hand, 11 demos, draw 1": (8, 6),
                           "stack_blocks: hand, 11 demos, draw 2": (7, 4)})
    b = synthetic_results({"stack_blocks: hand, 11 demos, draw 0": (3, 2)})
    out = compare([("a", a), ("b", b)])
    # draw 0 is Table I's stack_blocks row too: listed once, under Table I's label
    assert "| a | stack_blocks: hand | 9/10 | 0/10 | 9/10 |" in out and out.count("| 9/10 | 0/10 | 9/10 |") == 1
    assert "|  | stack_blocks: hand, 11 demos, draw 2 | 4/10 | 0/10 | 7/10 | 10 (3) |" in out
    assert "| a | ? | 3 | 6.3 (4) | 0.0 (0) | 8.0 (7) |" in out
    assert "| b | ? | 1 | 2.0 (2) | 0.0 (0) | 3.0 (3) |" in out  # rows without trials left out


def test_details_count_the_trials_that_went_on_on_the_reward():
    from tools.eval.report import build_tables

    results = synthetic_results(RUN)
    row = results["trials"][0]["row"]
    for t in [t for t in results["trials"] if t["row"] == row][:2]:
        t["fallback_after"] = 12
    details = next(t for t in build_tables(results) if t.key == "details")
    stops = {k: r[1] for k, r in zip(details.row_keys, details.rows, strict=True)}
    assert stops[row].endswith("(2 on the reward after the potential stalled)")
    assert not any("stalled" in v for k, v in stops.items() if k != row)
