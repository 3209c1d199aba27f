"""MCAP record and replay: real processes on a private loopback bus, byte-identical payloads, timing kept."""

import base64
import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader

from schemas import Frame, JointCommand, decode, encode, encode_frame
from schemas.export import json_schema
from schemas.signing import check_signature
from services.bus import Bus, BusSettings
from tools.mcap_io import McapRecorder, RecordingError, peek_stamp, read_messages, rename_rig, summarize
from tools.replay import replay_messages

PUBLISHER = Path(__file__).with_name("mcap_publisher.py")
N = 40
EXPECTED = {"eyehand/rr/robot/arm/command": N, "eyehand/rr/camera/main/frame": (N + 2) // 3, "eyehand/rr/extra/blob": N // 10}


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t

    def sleep(self, dt):
        self.t += dt


def test_peek_stamp_reads_messages_and_frames_without_unpacking_pixels():
    msg = JointCommand(session="test", robot="a", q=[1.0], stamp_ns=123456789, seq=4)
    assert peek_stamp(encode(msg)) == 123456789
    frame = encode_frame("main", np.zeros((400, 400, 3), np.uint8), seq=1, stamp_ns=987)
    assert peek_stamp(frame) == 987
    assert peek_stamp(b"\xc1garbage") is None
    assert peek_stamp(msgpack.packb([1, 2])) is None


def test_rename_rig_moves_only_the_rig_segment():
    assert rename_rig("eyehand/a/robot/arm/command", "b") == "eyehand/b/robot/arm/command"
    assert rename_rig("other/a/x", "b") == "other/a/x"
    with pytest.raises(ValueError, match="rig name"):
        rename_rig("eyehand/a/x", "bad/rig")


def test_replay_schedule_follows_log_times_scaled_by_rate():
    from tools.mcap_io import Recorded

    msgs = [Recorded("k", b"%d" % i, log_time=int(t * 1e9), publish_time=0) for i, t in enumerate([5.0, 5.1, 5.1, 6.0])]
    for rate, expected in ((1.0, [0, 0.1, 0.1, 1.0]), (2.0, [0, 0.05, 0.05, 0.5])):
        clock = FakeClock()
        sent = []
        stats = replay_messages(msgs, lambda k, p, sent=sent, clock=clock: sent.append(clock.t - 100.0), rate=rate, clock=clock, sleep=clock.sleep)
        assert sent == pytest.approx(expected) and stats.sent == 4 and stats.max_late == pytest.approx(0)
    clock = FakeClock()
    stats = replay_messages(msgs, lambda k, p: None, rate=0, clock=clock, sleep=clock.sleep)
    assert stats.elapsed == 0 and stats.sent == 4


def test_broken_recordings_are_named(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"definitely not mcap")
    with pytest.raises(RecordingError, match="bad.mcap is not a readable MCAP file"):
        summarize(bad)
    with pytest.raises(RecordingError, match="cannot read recording"):
        list(read_messages(tmp_path / "missing.mcap"))
    with pytest.raises(RecordingError, match="compression 'bzip'"):
        McapRecorder(tmp_path / "x.mcap", compression="bzip")


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> dict[str, Path]:
    """One real stream recorded twice at once, lossless and foxglove: `eyehand record` twice, the publisher in
    a third process (made once per module)."""
    eyehand_cmd = [sys.executable, "-m", "tools.cli"]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        free_port = s.getsockname()[1]
    folder = tmp_path_factory.mktemp("rec")
    out = {"lossless": folder / "run.mcap", "foxglove": folder / "run.foxglove.mcap"}
    total = sum(EXPECTED.values())
    recs = {profile: subprocess.Popen([*eyehand_cmd, "record", "eyehand/rr/**", "-o", str(path), "--port", str(free_port),
                                       "--max-messages", str(total), "--duration", "30"]
                                      + (["--profile", profile] if profile != "lossless" else []),
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for profile, path in out.items()}
    try:
        for rec in recs.values():
            while "recording eyehand/rr/**" not in (line := rec.stderr.readline()):
                assert line, "recorder died before subscribing"
        pub = subprocess.run([sys.executable, str(PUBLISHER), str(free_port), "rr", str(N)], capture_output=True,
                             text=True, timeout=30)
        assert pub.stdout.strip() == "sent", pub.stderr
        for profile, rec in recs.items():
            stdout, stderr = rec.communicate(timeout=30)
            assert rec.returncode == 0, stderr
            assert f"recorded {total} messages on 3 keys" in stdout, (profile, stdout)
    finally:
        for rec in recs.values():
            if rec.poll() is None:
                rec.kill()
                rec.wait()
    return out


@pytest.fixture(scope="module")
def recording(recordings) -> Path:
    return recordings["lossless"]


def test_record_writes_one_channel_per_key_with_schemas(recording):
    with open(recording, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
        assert counts == EXPECTED
        for channel in summary.channels.values():
            assert channel.message_encoding == "msgpack"
            if channel.topic.endswith("blob"):
                assert channel.schema_id == 0  # outside the eyehand schema
                continue
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema"
            assert json.loads(schema.data) == json_schema(schema.name)
            assert schema.name == {"command": "JointCommand", "frame": "Frame"}[channel.topic.rsplit("/", 1)[1]]
        last = 0
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            assert message.log_time >= last
            last = message.log_time
            if not channel.topic.endswith("blob"):
                body = msgpack.unpackb(message.data)
                assert message.publish_time == body["stamp_ns"]
                assert 0 <= message.log_time - body["stamp_ns"] < 1e9  # received after it was sent
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["eyehand"]["keyexpr"] == "eyehand/rr/**"


def test_replay_republishes_identical_payloads_with_the_original_timing(recording, eyehand_cmd, free_port):
    recorded = list(read_messages(recording))
    got: list[tuple[str, bytes, float]] = []
    lock = threading.Lock()

    def on_raw(key, payload):
        with lock:
            got.append((key, payload, time.monotonic()))

    # The subscriber is in another rig's namespace: --rig moves the keys.
    with Bus(BusSettings.loopback(free_port, rig="moved"), service="test") as bus:
        bus.subscribe_raw("eyehand/moved/**", on_raw)
        out = subprocess.run([*eyehand_cmd, "replay", str(recording), "--port", str(free_port), "--rig", "moved"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        end = time.monotonic() + 5
        while len(got) < len(recorded) and time.monotonic() < end:
            time.sleep(0.02)
    assert f"replayed {len(recorded)} of {len(recorded)} messages into rig moved" in out.stdout
    assert [k for k, _, _ in got] == [rename_rig(m.key, "moved") for m in recorded]
    assert [p for _, p, _ in got] == [m.payload for m in recorded]  # byte for byte
    want = np.diff([m.log_time / 1e9 for m in recorded])
    have = np.diff([t for _, _, t in got])
    err = np.abs(have - want)
    # Two shared CPU cores: most gaps within 5 ms, none off by more than 50 ms; the total span within 50 ms.
    assert np.median(err) < 0.005 and err.max() < 0.05, (np.median(err), err.max())
    assert abs(have.sum() - want.sum()) < 0.05


def test_replay_rate_and_key_filter(recording, eyehand_cmd, free_port):
    recorded = [m for m in read_messages(recording) if m.key.endswith("command")]
    got = []
    with Bus(BusSettings.loopback(free_port, rig="rr"), service="test") as bus:
        bus.subscribe_raw("eyehand/rr/**", lambda k, p: got.append((k, time.monotonic())))
        out = subprocess.run([*eyehand_cmd, "replay", str(recording), "--port", str(free_port), "--rate", "4",
                              "--keys", "eyehand/*/robot/**"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        end = time.monotonic() + 5
        while len(got) < len(recorded) and time.monotonic() < end:
            time.sleep(0.02)
    assert {k for k, _ in got} == {"eyehand/rr/robot/arm/command"} and len(got) == len(recorded)
    span = got[-1][1] - got[0][1]
    assert span == pytest.approx((recorded[-1].log_time - recorded[0].log_time) / 1e9 / 4, abs=0.03)
    bad = subprocess.run([*eyehand_cmd, "replay", str(recording), "--keys", "nothing/**"], capture_output=True,
                         text=True, timeout=30)
    assert bad.returncode == 2 and "no key of" in bad.stderr and "eyehand/rr/robot/arm/command" in bad.stderr


# --- the foxglove profile: JSON messages, frames as foxglove.RawImage ---


def by_key(messages) -> dict[str, list]:
    out: dict[str, list] = {}
    for m in messages:
        out.setdefault(m.key, []).append(m)
    return out


def stored(path: Path) -> list[tuple]:
    """(schema, channel, message) of every message of a file, as the mcap reader gives them."""
    with open(path, "rb") as f:
        return list(make_reader(f).iter_messages(log_time_order=True))


def test_foxglove_profile_decodes_every_message_with_the_schema_it_names(recordings):
    lossless = by_key(read_messages(recordings["lossless"]))
    frames = {f.seq: f for f in (decode(m.payload, Frame) for m in lossless["eyehand/rr/camera/main/frame"])}
    validators: dict[int, jsonschema.protocols.Validator] = {}
    names, images = {}, 0
    with open(recordings["foxglove"], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
        assert counts == EXPECTED
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["eyehand"]["profile"] == "foxglove"
    for schema, channel, message in stored(recordings["foxglove"]):
        assert channel.message_encoding == "json" and schema is not None and schema.encoding == "jsonschema"
        names[channel.topic] = schema.name
        if schema.id not in validators:
            doc = json.loads(schema.data)
            jsonschema.validators.validator_for(doc).check_schema(doc)
            validators[schema.id] = jsonschema.validators.validator_for(doc)(doc)
        body = json.loads(message.data)
        validators[schema.id].validate(body)  # raises with the path of the first field that does not fit
        if schema.name == "foxglove.RawImage":
            assert json.loads(schema.data)["properties"]["data"] == {"type": "string", "contentEncoding": "base64",
                                                                      "description": "Raw image data"}
            pixels = base64.b64decode(body["data"], validate=True)
            original = frames[body["eyehand"]["seq"]]
            assert (body["frame_id"], body["width"], body["height"], body["encoding"], body["step"]) == (
                "main", original.width, original.height, "rgb8", original.width * 3)
            assert np.array_equal(np.frombuffer(pixels, np.uint8).reshape(original.image().shape), original.image())
            t = original.capture_ns or original.stamp_ns
            assert body["timestamp"] == {"sec": t // 10**9, "nsec": t % 10**9}
            assert message.publish_time == original.stamp_ns
            images += 1
        elif schema.name == "eyehand.Opaque":
            assert base64.b64decode(body["data"], validate=True).startswith(b"not msgpack ")
        else:
            assert body["_t"] == schema.name and message.publish_time == body["stamp_ns"]
    assert names == {"eyehand/rr/robot/arm/command": "JointCommand", "eyehand/rr/camera/main/frame": "foxglove.RawImage",
                     "eyehand/rr/extra/blob": "eyehand.Opaque"}
    assert images == len(frames) == EXPECTED["eyehand/rr/camera/main/frame"]
    # Read back, the foxglove file gives the bus payloads of the same stream, byte for byte.
    again = by_key(read_messages(recordings["foxglove"]))
    assert {k: [m.payload for m in v] for k, v in again.items()} == {k: [m.payload for m in v] for k, v in lossless.items()}
    cmd = decode(again["eyehand/rr/robot/arm/command"][0].payload, JointCommand)  # its signature (base64 in JSON)
    check_signature(cmd.robot, cmd.session, cmd.seq, cmd.stamp_ns, cmd.q, cmd.sig)  # survives the round trip


def test_export_converts_both_ways_with_the_function_record_uses(recordings, eyehand_cmd, tmp_path):
    fox, back = tmp_path / "out" / "fox.mcap", tmp_path / "back.mcap"
    out = subprocess.run([*eyehand_cmd, "export", str(recordings["lossless"]), str(fox)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert f"exported {sum(EXPECTED.values())} messages on 3 keys" in out.stdout and "(foxglove profile)" in out.stdout
    src = stored(recordings["lossless"])
    exported = stored(fox)
    assert [(c.topic, m.log_time, m.publish_time) for _, c, m in exported] == [
        (c.topic, m.log_time, m.publish_time) for _, c, m in src]
    # The same JSON as `record --profile foxglove` wrote from the live stream.
    recorded = {k: [m.data for _, _, m in v] for k, v in by_key_stored(stored(recordings["foxglove"])).items()}
    assert {k: [m.data for _, _, m in v] for k, v in by_key_stored(exported).items()} == recorded
    with open(fox, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}["eyehand"]
    assert meta["profile"] == "foxglove" and meta["exported_from"] == "run.mcap" and meta["keyexpr"] == "eyehand/rr/**"
    out = subprocess.run([*eyehand_cmd, "export", str(fox), str(back), "--profile", "lossless"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert [(c.topic, c.message_encoding, m.data, m.log_time) for _, c, m in stored(back)] == [
        (c.topic, c.message_encoding, m.data, m.log_time) for _, c, m in src]
    assert not list(tmp_path.rglob("*.part"))


def by_key_stored(messages) -> dict[str, list]:
    out: dict[str, list] = {}
    for item in messages:
        out.setdefault(item[1].topic, []).append(item)
    return out


def test_replay_of_a_foxglove_recording_publishes_the_bus_messages(recordings, eyehand_cmd, free_port):
    want = by_key(read_messages(recordings["lossless"]))
    got: dict[str, list[bytes]] = {}
    lock = threading.Lock()

    def on_raw(key, payload):
        with lock:
            got.setdefault(key, []).append(payload)

    with Bus(BusSettings.loopback(free_port, rig="rr"), service="test") as bus:
        bus.subscribe_raw("eyehand/rr/**", on_raw)
        out = subprocess.run([*eyehand_cmd, "replay", str(recordings["foxglove"]), "--port", str(free_port), "--rate", "0"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        end = time.monotonic() + 5
        while sum(map(len, got.values())) < sum(EXPECTED.values()) and time.monotonic() < end:
            time.sleep(0.02)
    assert "(foxglove profile, converted back to msgpack)" in out.stdout
    assert got == {k: [m.payload for m in v] for k, v in want.items()}


def test_foxglove_profile_bad_input_is_named(recording, eyehand_cmd, tmp_path):
    for cmd in (["record", "-o", str(tmp_path / "x.mcap")], ["export", str(recording), str(tmp_path / "x.mcap")]):
        out = subprocess.run([*eyehand_cmd, *cmd, "--profile", "rosbag"], capture_output=True, text=True, timeout=30)
        assert out.returncode == 2 and "--profile: invalid choice: 'rosbag'" in out.stderr, out.stderr
    out = subprocess.run([*eyehand_cmd, "export", str(tmp_path / "missing.mcap"), str(tmp_path / "x.mcap")],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and "cannot read recording" in out.stderr and "missing.mcap" in out.stderr
    out = subprocess.run([*eyehand_cmd, "export", str(recording), str(recording)], capture_output=True, text=True,
                         timeout=30)
    assert out.returncode == 2 and "is the recording itself" in out.stderr
    assert not (tmp_path / "x.mcap").exists()
    with pytest.raises(RecordingError, match="profile 'rosbag' must be one of lossless, foxglove"):
        McapRecorder(tmp_path / "y.mcap", profile="rosbag")


def test_foxglove_recorder_leaves_out_payloads_it_cannot_convert(tmp_path):
    path = tmp_path / "f.mcap"
    with McapRecorder(path, profile="foxglove") as rec:
        assert rec.add("eyehand/a/camera/main/frame", encode_frame("main", np.zeros((4, 5, 3), np.uint8), seq=1), 10)
        assert not rec.add("eyehand/a/camera/main/frame", b"\xc1 not a frame", 20)
    assert rec.counts == {"eyehand/a/camera/main/frame": 1} and rec.skipped_count == 1
    assert "eyehand/a/camera/main/frame" in rec.skipped
    assert [m.log_time for m in read_messages(path)] == [10]


def test_replay_refuses_a_foxglove_file_it_cannot_convert_back(tmp_path, eyehand_cmd, free_port):
    """A RawImage written elsewhere (no eyehand fields): replay names the foxglove profile and stops."""
    from mcap.writer import Writer

    from tools.foxglove import RAW_IMAGE, RAW_IMAGE_SCHEMA

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(name=RAW_IMAGE, encoding="jsonschema", data=json.dumps(RAW_IMAGE_SCHEMA).encode())
        cid = w.register_channel(topic="eyehand/rr/camera/main/frame", message_encoding="json", schema_id=sid)
        body = {"timestamp": {"sec": 1, "nsec": 0}, "frame_id": "cam", "width": 1, "height": 1, "encoding": "rgb8",
                "step": 3, "data": base64.b64encode(b"abc").decode()}
        w.add_message(channel_id=cid, log_time=1, publish_time=1, data=json.dumps(body).encode())
        w.finish()
    with pytest.raises(RecordingError, match="foxglove profile.*eyehand fields"):
        list(read_messages(path))
    out = subprocess.run([*eyehand_cmd, "replay", str(path), "--wait", "0", "--port", str(free_port)], capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and "foxglove profile" in out.stderr and "Traceback" not in out.stderr, out.stderr


def test_a_carrier_hidden_frame_keeps_its_flag_through_the_foxglove_profile():
    from schemas import Frame
    from schemas.codec import decode, encode_frame
    from schemas.keys import camera_frame
    from tools.foxglove import RAW_IMAGE, RAW_IMAGE_SCHEMA, from_json, to_json

    img = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    for hidden in (True, False):
        payload = encode_frame("main", img, seq=3, world_seq=2, capture_ns=9, carrier_hidden=hidden)
        as_json = to_json(camera_frame("default", "main"), payload)
        jsonschema.validate(json.loads(as_json), RAW_IMAGE_SCHEMA)
        back = from_json(RAW_IMAGE, as_json)
        assert back == payload and decode(back, Frame).carrier_hidden is hidden
