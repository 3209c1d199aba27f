"""The task catalogue is one light module: the scene builds every entry, the plan reads it without MuJoCo."""

import subprocess
import sys

from schemas.tasks import SUCCESS_3D_LOOSE_M, SUCCESS_3D_M, SUCCESS_PX, TASKS, VARIATIONS, judge


def test_the_scene_builds_exactly_the_catalogue():
    from services.scene import TASKS as SCENE_TASKS
    from services.scene import VARIATIONS as SCENE_VARIATIONS

    assert list(SCENE_TASKS) and set(SCENE_TASKS) == set(TASKS)
    for name, t in SCENE_TASKS.items():
        assert (t.dof, t.description, t.object_rgb, t.target_rgb) == (
            TASKS[name].dof, TASKS[name].description, TASKS[name].object_rgb, TASKS[name].target_rgb)
    assert {n: v.description for n, v in SCENE_VARIATIONS.items()} == {n: v.description for n, v in VARIATIONS.items()}


def test_the_plan_and_the_catalogue_load_without_mujoco():
    code = ("import sys, tools.eval.plan as p, schemas.tasks; "
            "assert 'mujoco' not in sys.modules and 'services.scene' not in sys.modules, sorted(sys.modules); "
            "rows = p.build_plan(p.PlanSettings(tables=('I',), tasks=('plug_in_6dof',))).rows.values(); "
            "print(len(p.TASKS), next(r for r in rows if r.models).models[0].d)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [str(len(TASKS)), "6"]


def test_the_success_rule_is_strict_and_needs_a_measured_end():
    assert judge(SUCCESS_PX - 0.01, SUCCESS_3D_M - 1e-4) == {"success_px": True, "success_3d": True, "success_3d_2cm": True}
    assert judge(SUCCESS_PX, SUCCESS_3D_M) == {"success_px": False, "success_3d": False, "success_3d_2cm": True}
    assert judge(5.0, SUCCESS_3D_LOOSE_M) == {"success_px": True, "success_3d": False, "success_3d_2cm": False}
    assert judge(None, None) == {"success_px": False, "success_3d": False, "success_3d_2cm": False}
