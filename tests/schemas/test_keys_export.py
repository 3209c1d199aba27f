import json
import re

import pytest

from schemas import MESSAGE_TYPES, keys
from schemas.export import export_all


def test_keys_are_namespaced_and_typed():
    assert keys.camera_frame("rig1", "main") == "eyehand/rig1/camera/main/frame"
    assert keys.message_type_for(keys.camera_frame("r", "side")) == "Frame"
    assert keys.message_type_for(keys.robot_command("r", "arm6")) == "JointCommand"
    assert keys.message_type_for("eyehand/r/unknown") is None
    assert keys.alive("r", "robot", "arm6") == "eyehand/r/alive/robot/arm6"


@pytest.mark.parametrize("name", sorted(keys.KEYS))
def test_every_key_of_the_table_is_built_and_typed_alike(name):
    path, type_name = keys.KEYS[name]
    assert type_name in MESSAGE_TYPES
    builder = getattr(keys, name)  # one builder per entry, named as the entry
    args = ["rig1", *(["x-1"] if "{" in path else [])]
    key = builder(*args)
    assert key == "eyehand/rig1/" + re.sub(r"\{\w+\}", "x-1", path)
    assert keys.message_type_for(key) == type_name
    assert keys.message_type_for(key + "/more") is None and keys.message_type_for("x" + key) is None


@pytest.mark.parametrize("bad", ["a/b", "*", "", "x" * 65, "a b", "$x"])
def test_names_that_would_break_keys_are_refused(bad):
    with pytest.raises(ValueError, match="invalid"):
        keys.camera_frame("rig", bad)


def test_export_writes_one_schema_per_message(tmp_path):
    paths = export_all(tmp_path)
    assert len(paths) == len(MESSAGE_TYPES) and {p.name for p in paths} == {f"{n}.schema.json" for n in MESSAGE_TYPES}
    for p in paths:  # each file is the schema of the message it is named after
        assert json.loads(p.read_text())["properties"]["_t"]["const"] == p.name.removesuffix(".schema.json")
    frame = json.loads((tmp_path / "Frame.schema.json").read_text())
    assert {"_v", "_t", "data", "width"} <= set(frame["properties"])
    assert frame["additionalProperties"] is False
