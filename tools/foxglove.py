"""The `foxglove` recording profile: bus payloads as JSON messages that Foxglove and other MCAP viewers decode.

Each channel has message_encoding "json" and a schema of encoding "jsonschema":
- camera frames are `foxglove.RawImage` (Foxglove's documented JSON Schema: timestamp {sec, nsec},
  frame_id = the camera, width, height, encoding rgb8/mono8, step, data as base64). The Frame fields
  RawImage has no place for travel beside them in an `eyehand` object (seq, stamp_ns, world_seq,
  capture_ns), which the schema allows, so a replay gets the frame back whole;
- every other eyehand message is its fields as JSON with `_v` and `_t`, under the type's JSON Schema
  (`schemas.export.json_schema`), bytes fields (a command's signature) as base64 strings;
- payloads on keys outside the eyehand schema are `eyehand.Opaque`: the bytes as base64.

`to_json` and `from_json` convert one payload each way; `from_json(to_json(p))` is the message
of `p` encoded again, the same bytes for payloads our encoders wrote.
"""

from __future__ import annotations

import base64
import binascii
import json

import msgpack
import numpy as np

from schemas import keys
from schemas.codec import SCHEMA_VERSION, decode, encode, encode_frame
from schemas.errors import SchemaError
from schemas.export import json_schema
from schemas.messages import MESSAGE_TYPES, Frame

MESSAGE_ENCODING = "json"
RAW_IMAGE = "foxglove.RawImage"
OPAQUE = "eyehand.Opaque"

# Foxglove's RawImage JSON Schema (the field names, types and bounds of foxglove/schemas' RawImage.json).
RAW_IMAGE_SCHEMA: dict = {
    "title": RAW_IMAGE,
    "description": "A raw image",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
            },
            "description": "Timestamp of image",
        },
        "frame_id": {"type": "string", "description": "Frame of reference for the image (here: the camera name)"},
        "width": {"type": "integer", "minimum": 0, "description": "Image width"},
        "height": {"type": "integer", "minimum": 0, "description": "Image height"},
        "encoding": {"type": "string", "description": "Encoding of the raw image data, e.g. rgb8 or mono8"},
        "step": {"type": "integer", "minimum": 0, "description": "Byte length of a single row"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "Raw image data"},
    },
}

OPAQUE_SCHEMA: dict = {
    "title": OPAQUE,
    "description": "A payload on a key outside the eyehand schema, exactly as it was received.",
    "type": "object",
    "properties": {"data": {"type": "string", "contentEncoding": "base64", "description": "the payload bytes"}},
    "required": ["data"],
    "additionalProperties": False,
}

_FRAME_EXTRAS = ("seq", "stamp_ns", "world_seq", "capture_ns")
_CHANNELS = {"rgb8": 3, "mono8": 1}


def schema_name_for(key: str) -> str:
    """The schema a key's messages are written under in this profile."""
    type_name = keys.message_type_for(key)
    if type_name is None:
        return OPAQUE
    return RAW_IMAGE if type_name == "Frame" else type_name


def schema(name: str) -> dict:
    """The JSON Schema of a schema name of this profile."""
    if name == RAW_IMAGE:
        return RAW_IMAGE_SCHEMA
    if name == OPAQUE:
        return OPAQUE_SCHEMA
    if name not in MESSAGE_TYPES:
        raise KeyError(name)
    out = json_schema(name)
    out["description"] = out["description"].replace("Encoded as a msgpack map; bytes fields are msgpack bin.",
                                                    "Encoded as JSON; bytes fields are base64 strings.")
    for field in _bytes_fields(name):
        prop = out["properties"][field]
        prop.pop("format", None)
        prop["contentEncoding"] = "base64"
        if "maxLength" in prop:  # of the bytes; base64 takes 4 characters per 3
            prop["maxLength"] = 4 * -(-prop["maxLength"] // 3)
        if "default" in prop:
            prop["default"] = base64.b64encode(MESSAGE_TYPES[name].model_fields[field].default).decode("ascii")
    return out


def _bytes_fields(name: str) -> list[str]:
    return [f for f, info in MESSAGE_TYPES[name].model_fields.items() if info.annotation is bytes]


def _dumps(body: dict) -> bytes:
    return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()


def to_json(key: str, payload: bytes) -> bytes:
    """One bus payload as the JSON message of `schema_name_for(key)`; SchemaError if it does not decode."""
    name = schema_name_for(key)
    if name == OPAQUE:
        return _dumps({"data": base64.b64encode(payload).decode("ascii")})
    if name == RAW_IMAGE:
        frame = decode(payload, Frame, key=key)
        t = frame.capture_ns or frame.stamp_ns
        return _dumps({
            "timestamp": {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000},
            "frame_id": frame.camera,
            "width": frame.width,
            "height": frame.height,
            "encoding": frame.encoding,
            "step": frame.width * frame.channels,
            "data": base64.b64encode(frame.data).decode("ascii"),
            "eyehand": {k: getattr(frame, k) for k in _FRAME_EXTRAS}
            | ({"carrier_hidden": True} if frame.carrier_hidden else {})
            | ({"scene_hidden": True} if frame.scene_hidden else {}),
        })
    msg = decode(payload, MESSAGE_TYPES[name], key=key)
    body = msg.model_dump(mode="json", exclude=set(_bytes_fields(name)))
    body |= {f: base64.b64encode(getattr(msg, f)).decode("ascii") for f in _bytes_fields(name)}
    body["_v"] = SCHEMA_VERSION
    body["_t"] = name
    return _dumps(body)


def _b64(text: object, key: str | None, field: str = "data") -> bytes:
    if not isinstance(text, str):
        raise SchemaError(f"{field} must be a base64 string", key=key, field=field)
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise SchemaError(f"{field} is not valid base64", key=key, field=field) from None


def from_json(schema_name: str, data: bytes, *, key: str | None = None) -> bytes:
    """The bus payload (msgpack) of a JSON message of this profile; SchemaError if it is not one."""
    try:
        body = json.loads(data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise SchemaError(f"malformed JSON ({type(exc).__name__})", key=key) from None
    if not isinstance(body, dict):
        raise SchemaError(f"expected a JSON object, got {type(body).__name__}", key=key)
    if schema_name == OPAQUE:
        return _b64(body.get("data"), key)
    if schema_name == RAW_IMAGE:
        extras = body.get("eyehand")
        if not isinstance(extras, dict) or not all(isinstance(extras.get(k), int) for k in _FRAME_EXTRAS):
            raise SchemaError("a RawImage without its eyehand fields (seq, stamp_ns, world_seq, capture_ns) "
                              "was not written by eyehand and cannot be replayed", key=key, field="eyehand")
        channels = _CHANNELS.get(body.get("encoding"))  # type: ignore[arg-type]
        width, height = body.get("width"), body.get("height")
        if channels is None or not isinstance(width, int) or not isinstance(height, int):
            raise SchemaError(f"RawImage encoding {body.get('encoding')!r} or size is not an eyehand frame's "
                              f"(rgb8 or mono8)", key=key, field="encoding")
        if body.get("step") != width * channels:
            raise SchemaError(f"RawImage step {body.get('step')!r} is not width x channels", key=key, field="step")
        pixels = _b64(body.get("data"), key)
        if len(pixels) != width * height * channels:
            raise SchemaError(f"RawImage data has {len(pixels)} bytes, {height}x{width}x{channels} needs "
                              f"{width * height * channels}", key=key, field="data")
        image = np.frombuffer(pixels, np.uint8).reshape(height, width, channels)
        camera = body.get("frame_id")
        if not isinstance(camera, str):
            raise SchemaError("RawImage frame_id must be the camera name", key=key, field="frame_id")
        payload = encode_frame(camera, image, seq=extras["seq"], stamp_ns=extras["stamp_ns"],
                               world_seq=extras["world_seq"], capture_ns=extras["capture_ns"],
                               carrier_hidden=extras.get("carrier_hidden") is True,
                               scene_hidden=extras.get("scene_hidden") is True)
        decode(payload, Frame, key=key)  # the same checks as a frame from the bus
        return payload
    if schema_name not in MESSAGE_TYPES or schema_name == "Frame":
        raise SchemaError(f"schema {schema_name!r} is not one of the foxglove profile's", key=key)
    for field in _bytes_fields(schema_name):
        if field in body:
            body[field] = _b64(body[field], key, field)
    return encode(decode(msgpack.packb(body, use_bin_type=True), MESSAGE_TYPES[schema_name], key=key))
