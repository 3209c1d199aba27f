"""JSON Schema export, so clients in other languages can decode eyehand messages."""

from __future__ import annotations

import json
from pathlib import Path

from schemas.codec import SCHEMA_VERSION
from schemas.messages import MESSAGE_TYPES


def json_schema(name: str) -> dict:
    schema = MESSAGE_TYPES[name].model_json_schema()
    # Envelope fields added by the codec on the wire.
    schema.setdefault("properties", {})["_v"] = {"const": SCHEMA_VERSION, "description": "schema version"}
    schema["properties"]["_t"] = {"const": name, "description": "message type"}
    schema.setdefault("required", []).extend(["_v", "_t"])
    schema["description"] = (schema.get("description") or "") + " Encoded as a msgpack map; bytes fields are msgpack bin."
    return schema


def export_all(out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name in MESSAGE_TYPES:
        path = out_dir / f"{name}.schema.json"
        path.write_text(json.dumps(json_schema(name), indent=2) + "\n")
        written.append(path)
    return written
