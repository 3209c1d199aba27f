"""MCAP record and replay: real processes on a private loopback bus, byte-identical payloads, timing kept."""

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader

from schemas import JointCommand, encode, encode_frame
from schemas.export import json_schema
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
def recording(tmp_path_factory):
    """A real recording: `eyehand record` in one process, the publisher in another (made once per module)."""
    eyehand_cmd = [sys.executable, "-m", "tools.cli"]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        free_port = s.getsockname()[1]
    out = tmp_path_factory.mktemp("rec") / "run.mcap"
    total = sum(EXPECTED.values())
    rec = subprocess.Popen([*eyehand_cmd, "record", "eyehand/rr/**", "-o", str(out), "--port", str(free_port),
                            "--max-messages", str(total), "--duration", "30"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        while "recording eyehand/rr/**" not in (line := rec.stderr.readline()):
            assert line, "recorder died before subscribing"
        pub = subprocess.run([sys.executable, str(PUBLISHER), str(free_port), "rr", str(N)], capture_output=True,
                             text=True, timeout=30)
        assert pub.stdout.strip() == "sent", pub.stderr
        stdout, stderr = rec.communicate(timeout=30)
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait()
    assert rec.returncode == 0, stderr
    assert f"recorded {total} messages on 3 keys" in stdout
    return out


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
