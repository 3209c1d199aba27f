"""MCAP files of raw bus traffic: one channel per key, JSON Schemas embedded.

Layout (readable by Foxglove, `mcap` CLI and ROS 2 tools):
- channel topic = the Zenoh key; log_time = when the recorder received the sample, publish_time =
  the message's stamp_ns (the receive time when the payload carries none);
- profile "lossless" (the default): message_encoding "msgpack", payloads byte for byte as received;
  schema = the JSON Schema of the key's message type (`schemas.export.json_schema`), encoding
  "jsonschema", name = the type; keys outside the eyehand schema get no schema (id 0);
- profile "foxglove": message_encoding "json", frames as `foxglove.RawImage`, every channel with its
  JSON Schema (`tools.foxglove`); reading such a file gives the msgpack payloads back;
- a metadata record "eyehand" says what was recorded, from where, with which schema version and profile.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import msgpack
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from schemas import keys
from schemas.codec import SCHEMA_VERSION
from schemas.errors import SchemaError
from schemas.export import json_schema
from tools import foxglove

MESSAGE_ENCODING = "msgpack"
PROFILES = ("lossless", "foxglove")
SCHEMA_ENCODING = "jsonschema"
METADATA_NAME = "eyehand"
COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class RecordingError(ValueError):
    """An MCAP file is missing, unreadable, or not an eyehand recording."""


def peek_stamp(payload: bytes) -> int | None:
    """The `stamp_ns` of a msgpack-map payload, read without unpacking the rest (a frame's pixels)."""
    try:
        unpacker = msgpack.Unpacker(use_list=False, raw=False)
        # Feed only the head: every field before the pixels is small, and `data` comes last in frames.
        unpacker.feed(payload[:512])
        n = unpacker.read_map_header()
        for _ in range(n):
            key = unpacker.unpack()
            if key == "stamp_ns":
                value = unpacker.unpack()
                return value if isinstance(value, int) and value >= 0 else None
            unpacker.skip()
    except Exception:  # not msgpack, not a map, or stamp_ns beyond the head: no stamp to report
        return None
    return None


@dataclass
class Recorded:
    key: str
    payload: bytes
    log_time: int
    publish_time: int


class McapRecorder:
    """Appends (key, payload, receive time) to an MCAP file; registers channels and schemas on first sight."""

    def __init__(self, out: str | Path | IO[bytes], *, compression: str = "zstd", metadata: dict[str, str] | None = None,
                 profile: str = "lossless"):
        if compression not in COMPRESSION:
            raise RecordingError(f"compression {compression!r} must be one of {', '.join(COMPRESSION)}")
        if profile not in PROFILES:
            raise RecordingError(f"profile {profile!r} must be one of {', '.join(PROFILES)}")
        self.profile = profile
        self._file = open(out, "wb") if isinstance(out, str | Path) else None  # noqa: SIM115 (closed in close())
        self._writer = Writer(self._file or out, compression=COMPRESSION[compression])
        self._writer.start(profile="", library="eyehand")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.bytes: dict[str, int] = {}
        self.skipped: dict[str, str] = {}  # foxglove profile: key -> why its last unconvertible payload was left out
        self.skipped_count = 0
        self._closed = False
        self._writer.add_metadata(METADATA_NAME, {"schema_version": str(SCHEMA_VERSION), **(metadata or {}),
                                                  "profile": profile})

    def _schema_id(self, name: str, schema: dict) -> int:
        schema_id = self._schemas.get(name)
        if schema_id is None:
            schema_id = self._writer.register_schema(name=name, encoding=SCHEMA_ENCODING, data=json.dumps(schema).encode())
            self._schemas[name] = schema_id
        return schema_id

    def _channel(self, key: str) -> int:
        channel = self._channels.get(key)
        if channel is None:
            type_name = keys.message_type_for(key)
            if self.profile == "foxglove":
                name = foxglove.schema_name_for(key)
                schema_id, encoding = self._schema_id(name, foxglove.schema(name)), foxglove.MESSAGE_ENCODING
            else:
                schema_id = self._schema_id(type_name, json_schema(type_name)) if type_name is not None else 0
                encoding = MESSAGE_ENCODING
            meta = {"type": type_name} if type_name else {}
            channel = self._writer.register_channel(topic=key, message_encoding=encoding, schema_id=schema_id,
                                                    metadata=meta)
            self._channels[key] = channel
            self._seq[key] = 0
            self.counts[key] = 0
            self.bytes[key] = 0
        return channel

    def add(self, key: str, payload: bytes, log_time: int, publish_time: int | None = None) -> bool:
        """Write one payload; False where the foxglove profile cannot convert it (counted in `skipped`)."""
        channel = self._channel(key)
        if publish_time is None:
            stamp = peek_stamp(payload)
            publish_time = stamp if stamp is not None else log_time
        data = payload
        if self.profile == "foxglove":
            try:
                data = foxglove.to_json(key, payload)
            except SchemaError as exc:
                self.skipped[key] = str(exc)
                self.skipped_count += 1
                return False
        self._seq[key] += 1
        self._writer.add_message(channel_id=channel, log_time=log_time, data=data, publish_time=publish_time,
                                 sequence=self._seq[key] % 2**32)
        self.counts[key] += 1
        self.bytes[key] += len(data)
        return True

    def total(self) -> int:
        return sum(self.counts.values())

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        if self._file is not None:
            self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _open(path: str | Path) -> IO[bytes]:
    try:
        return open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"cannot read recording {path}: {exc.strerror or exc}") from None


def _bus_payload(path: str | Path, schema, channel, data: bytes) -> bytes:
    """The bus payload of a stored message: msgpack as stored; the foxglove profile's JSON converted back."""
    if channel.message_encoding != foxglove.MESSAGE_ENCODING or schema is None:
        return data
    try:
        return foxglove.from_json(schema.name, data, key=channel.topic)
    except SchemaError as exc:
        raise RecordingError(f"{path}: a JSON message (foxglove profile) does not convert back to a bus message: "
                             f"{exc}") from None


def read_messages(path: str | Path) -> Iterator[Recorded]:
    """Every message of a recording in log-time order, as the payload that was on the bus."""
    with _open(path) as f:
        try:
            for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
                yield Recorded(channel.topic, _bus_payload(path, schema, channel, message.data), message.log_time,
                               message.publish_time)
        except RecordingError:
            raise
        except Exception as exc:  # the mcap reader raises its own zoo of errors on damaged files
            raise RecordingError(f"{path} is not a readable MCAP file: {type(exc).__name__}: {exc}") from None


@dataclass
class Summary:
    topics: dict[str, int]  # key -> message count
    start_ns: int
    end_ns: int
    metadata: dict[str, str]

    @property
    def duration(self) -> float:
        return max(0, self.end_ns - self.start_ns) / 1e9


def summarize(path: str | Path) -> Summary:
    with _open(path) as f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
            metadata = {}
            for record in reader.iter_metadata():
                if record.name == METADATA_NAME:
                    metadata = dict(record.metadata)
        except Exception as exc:
            raise RecordingError(f"{path} is not a readable MCAP file: {type(exc).__name__}: {exc}") from None
    if summary is None or summary.statistics is None:
        raise RecordingError(f"{path} has no summary section (was the recording cut off before it finished?)")
    stats = summary.statistics
    topics = {summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()}
    return Summary(topics, stats.message_start_time, stats.message_end_time, metadata)


def rename_rig(key: str, rig: str) -> str:
    """The same key in another rig's namespace (replay into a different rig)."""
    old = keys.split_rig(key)
    if old is None:
        return key
    prefix = keys.rig_root(old)
    return keys.rig_root(rig) + key[len(prefix):]
