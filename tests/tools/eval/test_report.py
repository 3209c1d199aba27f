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
