import json

import pytest

from schemas import keys
from schemas.export import export_all


def test_keys_are_namespaced_and_typed():
    assert keys.camera_frame("rig1", "main") == "eyehand/rig1/camera/main/frame"
    assert keys.message_type_for(keys.camera_frame("r", "side")) == "Frame"
    assert keys.message_type_for(keys.robot_command("r", "arm6")) == "JointCommand"
    assert keys.message_type_for("eyehand/r/unknown") is None
    assert keys.alive("r", "robot", "arm6") == "eyehand/r/alive/robot/arm6"


@pytest.mark.parametrize("bad", ["a/b", "*", "", "x" * 65, "a b", "$x"])
def test_names_that_would_break_keys_are_refused(bad):
    with pytest.raises(ValueError, match="invalid"):
        keys.camera_frame("rig", bad)


def test_export_writes_one_schema_per_message(tmp_path):
    paths = export_all(tmp_path)
    assert len(paths) == 11
    frame = json.loads((tmp_path / "Frame.schema.json").read_text())
    assert {"_v", "_t", "data", "width"} <= set(frame["properties"])
    assert frame["additionalProperties"] is False
