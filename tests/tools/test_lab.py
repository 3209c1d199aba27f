from tools.lab import summarise, table


def _draw(name, cm2, field_cm):
    trials = [{"cm": 1.0 if i < cm2 else 9.0, "px": 5.0 if i < cm2 else 60.0, "moves": 40} for i in range(10)]
    return {"draw": f"/x/{name}", "field": {"max_offset_cm": field_cm, "above_goal_share": 0.01, "toward_share": 0.9},
            "trials": trials, "counts": {"px20": cm2, "cm1": cm2, "cm2": cm2, "n": 10}}


def test_summary_and_table_give_mean_and_worst_draw():
    draws = [_draw("a", 9, 0.0), _draw("b", 6, 3.0)]
    s = summarise(draws)
    assert s["cm2"] == {"mean": 7.5, "worst": 6} and s["field_max_cm"]["worst"] == 3.0
    md = table([{"tag": "r", "draws": draws, "summary": s}])
    assert "| r | a | 9/10 | 9/10 | 9/10 | 1.0 cm | 40 | 0.0 cm | 1.0% | 0.90 |" in md
    assert "| r | mean (worst) | 7.5 (6) |" in md
