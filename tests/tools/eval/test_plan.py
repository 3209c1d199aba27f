"""The evaluation plan: rows shared between tables run once, demo sets cover every model, bad input is named."""

import pytest
from pydantic import ValidationError

from tools.eval.plan import QUICK, PlanSettings, build_plan


def test_full_plan_shares_rows_between_tables():
    plan = build_plan(PlanSettings())
    entries = [e for es in plan.tables.values() for e in es]
    assert len(plan.rows) < len(entries)  # Table I's stack_blocks tool row is the ablation's default and a camera row
    by_label = {(e.table, e.label): e.row for e in entries}
    assert by_label[("ablation", "default (all improvements)")] == by_label[("I", "stack_blocks: tool")]
    assert by_label[("III", "plug_in: tool, 11 demos")] == by_label[("I", "plug_in: tool")]
    assert len(plan.tables["I"]) == 4 * 5 and len(plan.tables["II"]) == 7 * 2 and len(plan.tables["III"]) == 3
    assert plan.seeds == list(range(10))


def test_methods_are_what_the_report_says():
    plan = build_plan(PlanSettings(tables=("I",), tasks=("plug_in_6dof",), extra_demos=None))
    rows = {r.method: r for r in plan.rows.values()}
    paper, tool, eng = rows["paper"], rows["tool"], rows["engineered"]
    assert paper.step == "pinv" and paper.models[0].train.objective == "paper"
    assert paper.models[0].train.antisymmetric is False and paper.models[0].demos.carrier == "hand"
    assert tool.step == "transpose" and tool.models[0].demos.carrier == "gripper-tool" and tool.models[0].d == 6
    assert rows["hand"].models[0].demos.carrier == "hand" and rows["hand"].models[0].train == tool.models[0].train
    assert eng.models == () and eng.goal_demos is not None


def test_demo_sets_cover_the_largest_model_and_every_camera():
    plan = build_plan(PlanSettings(tables=("III", "cameras"), demo_counts=(1, 5)))
    needs = {ds.carrier: (n, cams) for ds, n, cams in plan.demo_needs().values() if ds.task == "stack_blocks"}
    assert needs["gripper-tool"] == (11, ("main", "side"))  # 2-camera rows need side videos; engineered needs demo 0
    plug = [n for ds, n, _ in plan.demo_needs().values() if ds.task == "plug_in"]
    assert plug == [11]


def test_ablation_switches_off_one_thing_per_row():
    plan = build_plan(PlanSettings(tables=("ablation",)))
    rows = [plan.rows[e.row] for e in plan.tables["ablation"]]
    base = rows[0]
    for r in rows[1:]:
        diffs = [k for k in ("objective", "input", "antisymmetric", "progress", "crop") if getattr(r.models[0].train, k)
                 != getattr(base.models[0].train, k)]
        # the paper objective also sets antisymmetric explicitly
        assert len(diffs) + (r.step != base.step) + (r.refine != base.refine) in (1, 2)


def test_quick_plan_is_small():
    plan = build_plan(PlanSettings(**QUICK))
    assert len(plan.rows) <= 6 and len(plan.seeds) == 2 and all(m.count <= 3 for m in plan.models().values())


@pytest.mark.parametrize("field,value", [("tables", ("IV",)), ("tasks", ("juggle",)), ("variations", ("fog",)),
                                               ("trials", 0), ("demo_counts", (0,))], ids=str)
def test_bad_settings_name_the_value(field, value):
    with pytest.raises(ValidationError) as e:
        PlanSettings(**{field: value})
    assert str(value if not isinstance(value, tuple) else value[0]) in str(e.value)


def test_ablation_rows_reach_the_trainer_and_the_controller():
    from pathlib import Path

    from tools.eval.runner import service_commands

    plan = build_plan(PlanSettings(tables=("ablation",)))
    by_label = {e.label: plan.rows[e.row] for e in plan.tables["ablation"]}
    change = by_label["the paper's input: T(ds) of the state change"]
    args = change.models[0].train.cli_args()
    assert args[args.index("--input") + 1] == "change"
    fixed = by_label["no refine (fixed trust region)"]
    ctl = service_commands(fixed, {"main": Path("m.safetensors")}, seed=0)["controller"]
    assert ctl[ctl.index("--refine") + 1] == "off"
    default = service_commands(by_label["default (all improvements)"], {"main": Path("m.safetensors")}, seed=0)
    assert "--refine" not in default["controller"]  # the controller's own default (on for learned)


def test_carriers_table_pairs_each_carrier_with_and_without_focus():
    plan = build_plan(PlanSettings(tables=("carriers",), demos=60))
    rows = [plan.rows[e.row] for e in plan.tables["carriers"]]
    assert [(r.models[0].demos.carrier, r.cameras, r.models[0].train.focus) for r in rows] == [
        ("hand", ("main", "side"), "off"), ("hand", ("main", "left"), "auto"),
        ("gripper-tool", ("main", "side"), "off"), ("gripper-tool", ("main", "left"), "auto")]
    args = rows[1].models[1].train.cli_args()
    assert args[args.index("--focus") + 1] == "auto" and args[args.index("--erase") + 1] == "2"
    whole = rows[0].models[0].train.cli_args()  # explicit, since train's defaults follow the demos' sidecars
    assert whole[whole.index("--focus") + 1] == "off" and whole[whole.index("--erase") + 1] == "0"
    tool = rows[3].models[0].train.cli_args()
    assert tool[tool.index("--erase") + 1] == "0"  # occluders cost the tool precision
    needs = {ds.carrier: cams for ds, _, cams in plan.demo_needs().values()}
    assert needs == {"hand": ("main", "left", "side"), "gripper-tool": ("main", "left", "side")}


def test_a_carrier_hidden_model_gets_a_camera_that_hides_the_robot(tmp_path):
    import json

    from tools.eval.runner import service_commands

    plan = build_plan(PlanSettings(tables=("ablation",)))
    row = next(plan.rows[e.row] for e in plan.tables["ablation"] if e.label == "default (all improvements)")
    assert row.controller == "learned"
    hidden, shown = tmp_path / "h.safetensors", tmp_path / "s.safetensors"
    for path, flag in ((hidden, True), (shown, False)):
        path.write_bytes(b"")
        (tmp_path / f"{path.name}.json").write_text(json.dumps({"input": {"carrier_hidden": flag}}))
    cams = {c: service_commands(row, {c: m for c in row.cameras}, seed=0)[f"camera-{row.cameras[0]}"]
            for c, m in (("hidden", hidden), ("shown", shown))}
    assert "--hide-carrier" in cams["hidden"] and "--hide-carrier" not in cams["shown"]
