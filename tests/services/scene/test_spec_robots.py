from pathlib import Path

import pytest
from pydantic import ValidationError

from services.scene import ROBOTS, TASKS, VARIATIONS, RobotConventionError, SceneSpec, check_robot
from services.scene.robots import ROBOT_DIR


def test_registries_hold_the_paper_tasks_and_variations():
    assert set(TASKS) == {"stack_blocks", "plug_in", "plug_in_6dof", "screw_driver"}
    assert set(VARIATIONS) == {"change_target1", "change_target2", "background1", "background2",
                               "object_occlusion", "target_occlusion", "change_illumination"}
    assert VARIATIONS["change_target1"].target_shift_m == 0.045 and VARIATIONS["change_target2"].target_yaw_deg == 40
    assert set(ROBOTS) == {"arm6", "gantry3"}


@pytest.mark.parametrize("field,value,needle", [("task", "juggle", "juggle"), ("variation", "fog", "fog"),
                                                 ("robot", "r2d2", "r2d2"), ("seed", -1, "seed")])
def test_bad_spec_names_the_bad_value(field, value, needle):
    with pytest.raises(ValidationError) as exc:
        SceneSpec(**{field: value})
    assert needle in str(exc.value)


def test_spec_accepts_a_robot_path_and_round_trips():
    spec = SceneSpec(robot=str(ROBOT_DIR / "gantry3.xml"), task="plug_in", variation="background2", seed=4)
    assert SceneSpec.model_validate(spec.model_dump(mode="json")) == spec


def test_shipped_robots_follow_the_convention():
    arm, gantry = check_robot("arm6"), check_robot("gantry3")
    assert arm.joint_names == tuple(f"j{i}" for i in range(1, 7)) and set(arm.joint_types) == {"hinge"}
    assert gantry.joint_names == ("j1", "j2", "j3") and set(gantry.joint_types) == {"slide"}
    assert (arm.lower < arm.upper).all() and (arm.lower <= arm.home).all() and (arm.home <= arm.upper).all()


def test_broken_robot_is_rejected_with_the_reason(tmp_path: Path):
    text = (ROBOT_DIR / "gantry3.xml").read_text().replace('name="grasp"', 'name="hold"')
    bad = tmp_path / "bad.xml"
    bad.write_text(text)
    with pytest.raises(RobotConventionError, match="grasp"):
        check_robot(str(bad))
    text = (ROBOT_DIR / "gantry3.xml").read_text().replace('name="j2" type', 'name="x" type').replace('joint="j2"', 'joint="x"')
    bad.write_text(text)
    with pytest.raises(RobotConventionError, match="j1..jn"):
        check_robot(str(bad))
