"""msgpack wire format: a map of the model's fields plus `_v` (schema version) and `_t` (type).

Decoding untrusted bytes raises only `SchemaError`, naming the key, the field and the reason.
"""

from __future__ import annotations

import time
from typing import TypeVar

import msgpack
import numpy as np
from pydantic import ValidationError

from schemas.errors import SchemaError
from schemas.messages import MAX_SIDE_PX, MESSAGE_TYPES, Frame, FrameHeader, Message

SCHEMA_VERSION = 1
MAX_FRAME_PAYLOAD = MAX_SIDE_PX * MAX_SIDE_PX * 3 + 65536
MAX_PAYLOAD = 1 << 20  # every message but frames

M = TypeVar("M", bound=Message)


def now_ns() -> int:
    return time.time_ns()


def encode(msg: Message) -> bytes:
    """Encode a validated message."""
    body = msg.model_dump(mode="python")
    body["_v"] = SCHEMA_VERSION
    body["_t"] = type(msg).__name__
    return msgpack.packb(body, use_bin_type=True)


_DATA_KEY = msgpack.packb("data")  # b"\xa4data"


def encode_frame(
    camera: str,
    image: np.ndarray,
    *,
    seq: int,
    stamp_ns: int | None = None,
    world_seq: int = -1,
    capture_ns: int = 0,
    carrier_hidden: bool = False,
    scene_hidden: bool = False,
) -> bytes:
    """Encode an (H, W, C) uint8 image as a Frame straight from its buffer (no .tobytes() copy).

    The map is standard msgpack with `data` last as bin32, so any msgpack reader decodes it and
    ours can slice the pixels out without a copy. (Writing into a reused bytearray measured slower
    end to end than this join: zenoh handles a fresh bytes object faster than a bytearray.)
    """
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise SchemaError(f"image must be uint8 (H, W[, C]), got {image.dtype} with shape {image.shape}", field="data")
    if image.ndim == 2:
        image = image[:, :, None]
    h, w, c = image.shape
    if c not in (1, 3) or not (0 < h <= MAX_SIDE_PX and 0 < w <= MAX_SIDE_PX):
        raise SchemaError(f"image shape {image.shape} outside (1..{MAX_SIDE_PX}, 1..{MAX_SIDE_PX}, 1|3)", field="data")
    pixels = memoryview(np.ascontiguousarray(image)).cast("B")
    head = {
        "_v": SCHEMA_VERSION,
        "_t": "Frame",
        "seq": seq,
        "stamp_ns": now_ns() if stamp_ns is None else stamp_ns,
        "camera": camera,
        "width": w,
        "height": h,
        "channels": c,
        "encoding": "rgb8" if c == 3 else "mono8",
        "world_seq": world_seq,
        "capture_ns": capture_ns,
    }
    if carrier_hidden:  # only when set: frames of cameras that do not hide stay as they were
        head["carrier_hidden"] = True
    if scene_hidden:
        head["scene_hidden"] = True
    packed = bytearray(msgpack.packb(head, use_bin_type=True))
    packed[0] = 0x80 | (len(head) + 1)  # fixmap header: one more entry, the pixels
    packed += _DATA_KEY + b"\xc6" + len(pixels).to_bytes(4, "big")
    return b"".join((packed, pixels))


def _decode_frame_fast(payload: bytes, key: str | None) -> Frame | None:
    """Zero-copy decode of frames laid out by encode_frame; None if the layout differs."""
    marker = payload.find(_DATA_KEY + b"\xc6", 0, 512)
    if marker < 1 or not (0x80 < payload[0] <= 0x8F):
        return None
    start = marker + len(_DATA_KEY) + 5
    size = int.from_bytes(payload[marker + len(_DATA_KEY) + 1 : start], "big")
    if start + size != len(payload):
        return None
    head_bytes = bytearray(payload[:marker])
    head_bytes[0] -= 1
    try:
        head = msgpack.unpackb(head_bytes, raw=False, strict_map_key=True)
    except Exception:
        return None
    if not isinstance(head, dict) or "data" in head:
        return None
    _check_envelope(head, Frame, key)
    try:
        header = FrameHeader.model_validate(head)
        header.check_pixels(size)
    except ValidationError as exc:
        field, reason = _first_error(exc)
        raise SchemaError(reason, key=key, field=field) from None
    except ValueError as exc:
        raise SchemaError(str(exc), key=key, field="data") from None
    return Frame.model_construct(**header.__dict__, data=memoryview(payload)[start:])


def _check_envelope(body: dict, cls: type[Message], key: str | None) -> None:
    version = body.pop("_v", None)
    if type(version) is not int or version != SCHEMA_VERSION:  # True == 1 in Python: a bool is no version
        raise SchemaError(f"unknown schema version {version!r} (this build speaks {SCHEMA_VERSION})", key=key, field="_v")
    type_name = body.pop("_t", None)
    if type_name != cls.__name__:
        raise SchemaError(f"message type {type_name!r} where {cls.__name__} was expected", key=key, field="_t")


def _first_error(exc: ValidationError) -> tuple[str, str]:
    err = exc.errors(include_url=False)[0]
    field = ".".join(str(p) for p in err.get("loc", ())) or None
    return field or "", err.get("msg", "invalid")


def decode(payload: bytes | bytearray | memoryview, cls: type[M], *, key: str | None = None) -> M:
    """Decode bytes into `cls`, or raise SchemaError saying which key, field and why."""
    limit = MAX_FRAME_PAYLOAD if cls is Frame else MAX_PAYLOAD
    if len(payload) > limit:
        raise SchemaError(f"payload of {len(payload)} bytes exceeds the {limit}-byte limit for {cls.__name__}", key=key)
    if cls is Frame and isinstance(payload, bytes):
        fast = _decode_frame_fast(payload, key)
        if fast is not None:
            return fast
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except (msgpack.ExtraData, ValueError, TypeError, msgpack.UnpackException) as exc:
        raise SchemaError(f"malformed or truncated msgpack ({type(exc).__name__})", key=key) from None
    except Exception as exc:  # msgpack may raise others (e.g. RecursionError) on hostile input
        raise SchemaError(f"undecodable payload ({type(exc).__name__})", key=key) from None
    if not isinstance(body, dict):
        raise SchemaError(f"expected a msgpack map, got {type(body).__name__}", key=key)
    _check_envelope(body, cls, key)
    try:
        return cls.model_validate(body)
    except ValidationError as exc:
        field, reason = _first_error(exc)
        raise SchemaError(reason, key=key, field=field) from None


def decode_any(payload: bytes, *, key: str | None = None) -> Message:
    """Decode a message whose type is read from its `_t` field (monitor, record)."""
    try:
        head = msgpack.unpackb(payload, raw=False, strict_map_key=True) if len(payload) <= MAX_FRAME_PAYLOAD else None
    except Exception:
        raise SchemaError("malformed or truncated msgpack", key=key) from None
    if not isinstance(head, dict) or head.get("_t") not in MESSAGE_TYPES:
        raise SchemaError("not an eyehand message (missing or unknown _t)", key=key, field="_t")
    return decode(payload, MESSAGE_TYPES[head["_t"]], key=key)


def peek_type(payload: bytes) -> str | None:
    """The `_t` of a payload without validating it, or None."""
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception:
        return None
    return body.get("_t") if isinstance(body, dict) and isinstance(body.get("_t"), str) else None
