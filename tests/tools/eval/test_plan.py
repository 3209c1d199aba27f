"""The evaluation plan: rows shared between tables run once, demo sets cover every model, the learned
rows follow today's recipe (train's own defaults, two cameras, scene-hidden demos for pale colours),
Table III runs each count on independent demo draws, and bad input is named."""

from pathlib import Path

import pytest
from pydantic import ValidationError

from tools.eval.plan import (
    QUICK,
    TABLES,
    DemoSet,
    ModelSpec,
    PlanSettings,
    TrainOptions,
    build_plan,
    learned_recipe,
)


def entries_by_label(plan):
    return {(e.table, e.label): e for es in plan.tables.values() for e in es}


def test_full_plan_shares_rows_between_tables():
    plan = build_plan(PlanSettings())
    entries = [e for es in plan.tables.values() for e in es]
    assert len(plan.rows) < len(entries)
    by_label = {k: e.row for k, e in entries_by_label(plan).items()}
    hand = by_label[("I", "stack_blocks: hand")]  # the recipe's row is every other table's reference
    assert by_label[("ablation", "default (all improvements)")] == hand
    varied = plan.rows[by_label[("II", "change_target1: hand")]]
    assert varied.key() != hand and varied.models == plan.rows[hand].models  # the same models on a varied scene
    assert by_label[("cameras", "hand, main+left")] == hand
    assert by_label[("III", "stack_blocks: hand, 11 demos, draw 0")] == hand
    assert by_label[("III", "plug_in: hand, 11 demos, draw 0")] == by_label[("I", "plug_in: hand")]
    # 4 methods per task; the extra-demos row only when asked for, and on stack_blocks only
    assert len(plan.tables["I"]) == 4 * 4 and not any("60 demos" in label for _, label in by_label)
    extra = {label for t, label in entries_by_label(build_plan(PlanSettings(extra_demos=60)))}
    assert "stack_blocks: hand, 60 demos" in extra and sum("60 demos" in label for label in extra) == 1
    assert len(plan.tables["II"]) == 7 * 2 and len(plan.tables["III"]) == 2 * 3 * 3
    assert plan.seeds == list(range(10))
    assert TABLES == tuple(plan.tables) and "carriers" not in TABLES


def test_methods_are_what_the_report_says():
    plan = build_plan(PlanSettings(tables=("I",), tasks=("plug_in_6dof",), extra_demos=None))
    rows = {r.method: r for r in plan.rows.values()}
    paper, hand, tool, eng = rows["paper"], rows["hand"], rows["tool"], rows["engineered"]
    assert paper.step == "pinv" and paper.cameras == ("main",) and paper.models[0].train.objective == "paper"
    assert paper.servo_args == ("--learned-signal", "reward")  # the paper servos on the reward
    assert paper.models[0].train.antisymmetric is False and paper.models[0].demos.carrier == "hand"
    assert not paper.models[0].demos.hide_carrier  # the paper's network sees the hand
    args = paper.models[0].train.cli_args()  # gray whole frames whatever train's defaults would pick
    assert args[args.index("--colour") + 1] == "gray" and "--no-crop" in args
    assert args[args.index("--focus") + 1] == "off" and args[args.index("--erase") + 1] == "0"
    assert tool.step == "transpose" and tool.models[0].demos.carrier == "gripper-tool" and tool.models[0].d == 6
    assert hand.models[0].demos.carrier == "hand" and hand.models[0].train == tool.models[0].train
    assert hand.cameras == tool.cameras == eng.cameras == ("main", "left")
    assert [m.camera for m in hand.models] == ["main", "left"]
    assert eng.models == () and eng.goal_demos is not None and eng.goal_demos.carrier == "gripper-tool"


def test_tasks_with_pale_parts_hide_the_scene_and_leave_focus_to_train():
    assert learned_recipe("plug_in").hide_scene and learned_recipe("plug_in_6dof").hide_scene  # white socket
    assert learned_recipe("screw_driver").hide_scene  # its gray shaft, whose tip reaches the goal
    assert not learned_recipe("stack_blocks").hide_scene  # a red block on a blue one: focus colours
    assert not any(learned_recipe(t).hide_carrier for t in ("plug_in", "stack_blocks"))
    assert learned_recipe("plug_in", "none") == (("main", "left"), True, False)  # whole frames, carrier hidden
    assert learned_recipe("stack_blocks", "all").hide_scene and not learned_recipe("stack_blocks", "none").hide_scene
    with pytest.raises(ValueError, match="hide_scene 'some'"):
        learned_recipe("plug_in", "some")
    plan = build_plan(PlanSettings(tables=("I", "III"), tasks=("plug_in", "stack_blocks"), extra_demos=None))
    for r in plan.rows.values():
        for m in r.models:
            args = m.train.cli_args()
            if r.method in ("hand", "tool"):
                assert m.demos.hide_scene == (r.task == "plug_in") and not m.demos.hide_carrier, r.label()
                assert "--focus" not in args and "--erase" not in args and "--goal-peak" not in args, r.label()
                assert r.cameras == ("main", "left")
    assert any(ds.hide_scene for ds, _, _ in plan.demo_needs().values())
    whole = build_plan(PlanSettings(tables=("I",), tasks=("plug_in",), extra_demos=None, hide_scene="none"))
    assert all(m.demos.hide_carrier for r in whole.rows.values() if r.method == "hand" for m in r.models)


def test_train_options_pass_only_what_a_row_sets():
    args = TrainOptions().cli_args()
    assert "--focus" not in args and "--erase" not in args and "--goal-peak" not in args
    args = TrainOptions(focus="off", erase=0, goal_peak=0).cli_args()
    assert args[args.index("--focus") + 1] == "off" and args[args.index("--erase") + 1] == "0"
    assert args[args.index("--goal-peak") + 1] == "0"


def test_the_input_size_is_trains_default_in_every_place_that_names_it():
    import argparse

    from tools.train.cli import add_arguments
    from tools.train.trainer import TrainSettings

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert parser.get_default("size") == TrainSettings().size == TrainOptions().size


def test_demo_sets_hide_the_carrier_in_demos_generate(tmp_path):
    from tools.eval.artifacts import demos_args

    hidden = demos_args(DemoSet(task="plug_in", carrier="hand", hide_carrier=True), 3, tmp_path, ["main", "left"])
    shown = demos_args(DemoSet(task="plug_in", carrier="hand"), 3, tmp_path, ["main"])
    scene = demos_args(DemoSet(task="plug_in", carrier="hand", hide_scene=True), 3, tmp_path, ["main"])
    assert "--hide-carrier" in hidden and "--hide-carrier" not in shown and "--hide-scene" not in hidden + shown
    assert "--hide-scene" in scene
    assert hidden[hidden.index("--cameras") + 1] == "main,left"


def test_hiding_the_carrier_and_the_goal_peak_switch_decide_the_keys():
    ds = DemoSet(task="stack_blocks", carrier="hand", seed=1, codec="lossless")
    assert ds.key() != DemoSet(task="stack_blocks", carrier="hand", seed=1, codec="lossless", hide_carrier=True).key()
    m = ModelSpec(demos=ds, count=11, camera="left", train=TrainOptions(focus="auto", erase=2))
    assert m.key() != m.model_copy(update={"train": TrainOptions(focus="auto", erase=2, goal_peak=0)}).key()


def test_table_iii_runs_every_count_on_independent_draws():
    plan = build_plan(PlanSettings(tables=("I", "III"), tasks=("plug_in", "stack_blocks"), draws=3, extra_demos=None))
    entries = plan.tables["III"]
    cells = {}
    for e in entries:
        r = plan.rows[e.row]
        cells[(r.task, r.models[0].count, r.models[0].demos.seed)] = e
    assert set(cells) == {(t, n, d) for t in ("plug_in", "stack_blocks") for n in (1, 5, 11) for d in range(3)}
    assert len({e.row for e in entries}) == len(entries)  # every draw its own row
    e = cells[("plug_in", 5, 1)]
    assert e.label == "plug_in: hand, 5 demos, draw 1" and e.paper == "5"
    assert all(cells[("stack_blocks", n, d)].paper is None for n in (1, 5, 11) for d in range(3))
    table1 = {e.label: e.row for e in plan.tables["I"]}
    assert cells[("stack_blocks", 11, 0)].row == table1["stack_blocks: hand"]
    assert cells[("plug_in", 11, 0)].row == table1["plug_in: hand"]
    assert cells[("plug_in", 11, 1)].row != table1["plug_in: hand"]
    # each draw's counts share one demo set, rendered for the largest; draws share none
    sets = {(ds.task, ds.seed): n for ds, n, _ in plan.demo_needs().values() if ds.carrier == "hand"
            and ds.hide_scene == (ds.task == "plug_in")}
    assert sets == {(t, d): 11 for t in ("plug_in", "stack_blocks") for d in range(3)}


def test_table_iii_follows_the_tasks_asked_for():
    plan = build_plan(PlanSettings(tables=("III",), tasks=("stack_blocks",), draws=2, demo_counts=(1, 5)))
    assert {plan.rows[e.row].task for e in plan.tables["III"]} == {"stack_blocks"} and len(plan.tables["III"]) == 3 * 2


def test_the_reference_method_is_hand_when_asked_for():
    def ref(methods):
        plan = build_plan(PlanSettings(tables=("II",), variations=("background1",), methods=methods))
        return {plan.rows[e.row].method for e in plan.tables["II"]} - {"engineered"}

    assert ref(("paper", "hand", "tool", "engineered")) == {"hand"}
    assert ref(("paper", "tool")) == {"tool"} and ref(("paper",)) == {"paper"} and ref(("engineered",)) == {"hand"}


def test_demo_sets_cover_the_largest_model_and_every_camera():
    plan = build_plan(PlanSettings(tables=("III", "cameras"), demo_counts=(1, 5), draws=2))
    needs = {(ds.carrier, ds.seed): (n, cams) for ds, n, cams in plan.demo_needs().values() if ds.task == "stack_blocks"}
    assert needs[("hand", 0)] == (11, ("main", "left")) and needs[("hand", 1)] == (11, ("main", "left"))
    assert needs[("gripper-tool", 0)] == (1, ("main", "left"))  # the engineered rows need demo 0 only
    plug = sorted((ds.seed, n) for ds, n, _ in plan.demo_needs().values() if ds.task == "plug_in")
    assert plug == [(0, 11), (1, 11)]


ABLATION_FIELDS = ("objective", "input", "antisymmetric", "progress", "crop", "colour", "focus", "erase", "goal_peak")


def test_ablation_switches_one_change_back_per_row():
    plan = build_plan(PlanSettings(tables=("ablation", "I"), tasks=("stack_blocks",)))
    rows = [plan.rows[e.row] for e in plan.tables["ablation"]]
    base = rows[0]
    assert base.key() == next(e.row for e in plan.tables["I"] if e.label == "stack_blocks: hand")
    assert base.cameras == ("main", "left") and base.models[0].train == TrainOptions()
    changed = set()
    for r in rows[1:]:
        assert r.cameras == base.cameras and r.models[0].demos == base.models[0].demos
        diffs = [k for k in ABLATION_FIELDS if getattr(r.models[0].train, k) != getattr(base.models[0].train, k)]
        diffs += ["step"] * (r.step != base.step) + ["refine"] * (r.refine != base.refine)
        diffs += ["signal"] * (r.servo_args != base.servo_args)
        # the paper objective also sets antisymmetric; whole frames are focus off and no occluders; the
        # step rule and refine are the reward signal's, so their rows servo on the reward
        assert len(diffs) == 1 or set(diffs) in ({"objective", "antisymmetric"}, {"focus", "erase"},
                                                 {"step", "signal"}, {"refine", "signal"}), diffs
        assert "signal" not in diffs or r.servo_args == ("--learned-signal", "reward"), r.servo_args
        changed |= set(diffs)
    assert changed == set(ABLATION_FIELDS) | {"step", "refine", "signal"}
    assert base.servo_args == ()  # the recipe servos on the controller's defaults
    by_label = {e.label: plan.rows[e.row] for e in plan.tables["ablation"]}
    whole = by_label["whole frames (--focus off --erase 0)"].models[0].train.cli_args()
    assert whole[whole.index("--focus") + 1] == "off" and whole[whole.index("--erase") + 1] == "0"
    peak = by_label["no goal peak (--goal-peak 0)"].models[0].train.cli_args()
    assert peak[peak.index("--goal-peak") + 1] == "0" and "--focus" not in peak


def test_cameras_table_compares_one_camera_with_two():
    plan = build_plan(PlanSettings(tables=("cameras",)))
    assert [(plan.rows[e.row].method, plan.rows[e.row].cameras) for e in plan.tables["cameras"]] == [
        ("hand", ("main",)), ("hand", ("main", "left")), ("engineered", ("main",)), ("engineered", ("main", "left"))]


def test_quick_plan_is_small():
    plan = build_plan(PlanSettings(**QUICK))
    assert len(plan.rows) <= 6 and len(plan.seeds) == 2 and all(m.count <= 3 for m in plan.models().values())
    assert {r.task for r in plan.rows.values()} == {"stack_blocks"} and len(plan.models()) <= 4
    assert {ds.seed for ds, _, _ in plan.demo_needs().values()} == {0}  # one draw


def test_estimate_counts_cameras_and_draws(tmp_path):
    from tools.eval.artifacts import estimate_s

    def est(**kw):
        s = dict(tables=("III",), tasks=("stack_blocks",), demo_counts=(11,), draws=1)
        return estimate_s(build_plan(PlanSettings(**{**s, **kw})), tmp_path, 1)

    one = est()
    three = est(draws=3)
    assert three["demos_s"] == pytest.approx(3 * one["demos_s"]) and three["train_s"] == pytest.approx(3 * one["train_s"])
    assert one["fields_s"] > 0 and three["fields_s"] == pytest.approx(3 * one["fields_s"])  # one per learned row
    plan = build_plan(PlanSettings(tables=("cameras",), methods=("hand",)))
    by_cams = {plan.rows[e.row].cameras: plan.rows[e.row] for e in plan.tables["cameras"] if plan.rows[e.row].models}
    single = plan.model_copy(update={"rows": {"x": by_cams[("main",)]}})
    double = plan.model_copy(update={"rows": {"x": by_cams[("main", "left")]}})
    e1, e2 = estimate_s(single, tmp_path, 1), estimate_s(double, tmp_path, 1)
    assert e2["demos_s"] == pytest.approx(2 * e1["demos_s"]) and e2["train_s"] == pytest.approx(2 * e1["train_s"])
    from tools.eval.artifacts import COST_ROW_START_S

    # a row's start once, its trials per camera (one job: no parallel factor)
    assert e2["trials_s"] - COST_ROW_START_S == pytest.approx(2 * (e1["trials_s"] - COST_ROW_START_S))


def test_estimate_leaves_out_rows_the_cache_holds(tmp_path):
    from tools.eval.artifacts import estimate_s
    from tools.eval.runner import RowCache

    plan = build_plan(PlanSettings(tables=("I",), tasks=("stack_blocks",), methods=("engineered",)))
    (row,) = plan.rows.values()
    assert estimate_s(plan, tmp_path, 1)["trials_s"] > 0
    folder = RowCache(tmp_path / "rows", plan.seeds, 600.0).folder(row)
    folder.mkdir(parents=True)
    (folder / "trials.json").write_text("[]")
    assert estimate_s(plan, tmp_path, 1)["trials_s"] == 0
    assert estimate_s(plan, tmp_path, 1, trial_timeout_s=60.0)["trials_s"] > 0  # another timeout: other trials


@pytest.mark.parametrize("field,value", [("tables", ("IV",)), ("tables", ("carriers",)), ("tasks", ("juggle",)),
                                         ("variations", ("fog",)), ("trials", 0), ("demo_counts", (0,))], ids=str)
def test_bad_settings_name_the_value(field, value):
    with pytest.raises(ValidationError) as e:
        PlanSettings(**{field: value})
    assert str(value if not isinstance(value, tuple) else value[0]) in str(e.value)


def test_ablation_rows_reach_the_trainer_and_the_controller():
    from tools.eval.runner import service_commands

    plan = build_plan(PlanSettings(tables=("ablation",)))
    by_label = {e.label: plan.rows[e.row] for e in plan.tables["ablation"]}
    change = by_label["the paper's input: T(ds) of the state change"]
    args = change.models[0].train.cli_args()
    assert args[args.index("--input") + 1] == "change"
    models = {"main": Path("m.safetensors"), "left": Path("l.safetensors")}
    fixed = by_label["no refine (fixed trust region, reward signal)"]
    ctl = service_commands(fixed, models, seed=0)["controller"]
    assert ctl[ctl.index("--refine") + 1] == "off" and ctl[ctl.index("--learned-signal") + 1] == "reward"
    default = service_commands(by_label["default (all improvements)"], models, seed=0)
    assert "--refine" not in default["controller"]  # the controller's own default (on for learned)
    assert {"camera-main", "camera-left"} <= set(default)


def test_a_carrier_or_scene_hidden_model_gets_a_camera_that_renders_alike(tmp_path):
    import json

    from tools.eval.runner import service_commands

    plan = build_plan(PlanSettings(tables=("I",), tasks=("plug_in",), methods=("hand",)))
    [row] = plan.rows.values()
    assert row.controller == "learned" and row.models[0].demos.hide_scene
    inputs = {"scene": {"carrier_hidden": True, "scene_hidden": True}, "carrier": {"carrier_hidden": True},
              "shown": {"carrier_hidden": False}}
    for name, pre in inputs.items():
        path = tmp_path / f"{name}.safetensors"
        path.write_bytes(b"")
        (tmp_path / f"{path.name}.json").write_text(json.dumps({"input": pre}))
        cmds = service_commands(row, {c: path for c in row.cameras}, seed=0)
        for c in row.cameras:
            flags = [a for a in cmds[f"camera-{c}"] if a.startswith("--hide")]
            assert flags == {"scene": ["--hide-scene"], "carrier": ["--hide-carrier"], "shown": []}[name]


def test_train_and_servo_args_reach_the_recipe_rows_but_not_the_papers():
    from tools.eval.runner import service_commands

    plain = build_plan(PlanSettings(tables=("I",), tasks=("stack_blocks",), extra_demos=None))
    s = PlanSettings(tables=("I",), tasks=("stack_blocks",), extra_demos=None, train_args=("--ensemble", "0.35,0.8"),
                     servo_args=("--reprobe-after", "2"))
    plan = build_plan(s)
    by_method = {r.method: r for r in plan.rows.values()}
    hand, paper = by_method["hand"], by_method["paper"]
    assert all(m.train.cli_args()[-2:] == ["--ensemble", "0.35,0.8"] for m in hand.models)
    assert "--ensemble" not in paper.models[0].train.cli_args() and paper.servo_args == ("--learned-signal", "reward")
    # other options, other models and rows: nothing is answered from the plain recipe's cache
    assert not set(plan.models()) & {m.key() for r in plain.rows.values() if r.method != "paper" for m in r.models}
    cmds = service_commands(hand, {c: Path(f"/m/{c}.safetensors") for c in hand.cameras}, seed=0)
    assert cmds["controller"][-2:] == ["--reprobe-after", "2"]


def test_eval_refuses_bad_train_or_servo_args_before_any_work(eyehand_cmd, tmp_path):
    import subprocess

    for flag, value, said in (("--train-args", "--no-such-option", "unrecognized"),
                              ("--servo-args", "--reprobe-after 0", "reprobe_after")):
        done = subprocess.run([*eyehand_cmd, "eval", "--quick", f"{flag}={value}", "--cache-dir", str(tmp_path)],
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and said in done.stderr, done.stderr
        assert not any(tmp_path.iterdir())  # nothing rendered or trained


def test_a_retrained_model_gets_rows_of_its_own_in_the_row_cache(tmp_path):
    """A model spec's key names its demos and options, not the training code: rows finished with
    other weights (before a default changed, say) must not answer for the new model."""
    from tools.eval.runner import RowCache

    plan = build_plan(PlanSettings(tables=("I",), tasks=("stack_blocks",), methods=("hand",), extra_demos=None))
    row = next(iter(plan.rows.values()))
    paths = {}
    for m in row.models:
        paths[m.key()] = tmp_path / f"{m.camera}.safetensors"
        paths[m.key()].write_bytes(b"weights A")
    before = RowCache(tmp_path / "rows", plan.seeds, 600.0, paths).folder(row)
    assert RowCache(tmp_path / "rows", plan.seeds, 600.0, paths).folder(row) == before  # same files: same rows
    paths[row.models[0].key()].write_bytes(b"weights B")
    assert RowCache(tmp_path / "rows", plan.seeds, 600.0, paths).folder(row) != before


def test_rows_drive_the_robot_asked_for_with_the_same_models():
    from tools.eval.runner import service_commands

    arm = build_plan(PlanSettings(tables=("I",), tasks=("stack_blocks",), methods=("hand", "engineered"), extra_demos=None))
    gantry = build_plan(PlanSettings(tables=("I",), tasks=("stack_blocks",), methods=("hand", "engineered"),
                                     extra_demos=None, robot="gantry3"))
    assert {r.robot for r in gantry.rows.values()} == {"gantry3"} and {r.robot for r in arm.rows.values()} == {"arm6"}
    assert set(gantry.rows).isdisjoint(arm.rows)  # their trials are cached apart
    assert sorted(gantry.models()) == sorted(arm.models())  # one training serves both
    row = next(r for r in gantry.rows.values() if r.controller == "learned")
    cmds = service_commands(row, {c: Path(f"{c}.safetensors") for c in row.cameras}, seed=3)
    for name in ("robot-sim", "controller"):
        assert cmds[name][cmds[name].index("--robot") + 1] == "gantry3"
    with pytest.raises(ValidationError, match="robot 'ur5' invalid"):
        PlanSettings(robot="ur5")
