import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from schemas import (
    MESSAGE_TYPES,
    ControllerStatus,
    Frame,
    Health,
    HeldFrames,
    JointCommand,
    JointState,
    RewardPairQuery,
    RewardPairReply,
    RewardVector,
    RobotInfo,
    SceneRef,
    SchemaError,
    ServoGoal,
    ServoSummary,
    SimReset,
    WorldState,
    decode,
    decode_any,
    encode,
    encode_frame,
)
from schemas.codec import MAX_PAYLOAD
from schemas.messages import KeyCount, SectionTiming

names = st.from_regex(r"^[A-Za-z0-9_\-.]{1,12}$", fullmatch=True)
floats = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
u63 = st.integers(0, 2**62)


@st.composite
def joint_lists(draw, n=None):
    n = draw(st.integers(1, 8)) if n is None else n
    return draw(st.lists(floats, min_size=n, max_size=n))


@st.composite
def messages(draw):
    kind = draw(st.sampled_from(sorted(MESSAGE_TYPES)))
    seq, stamp = draw(u63), draw(u63)
    if kind == "Frame":
        h, w, c = draw(st.integers(1, 6)), draw(st.integers(1, 6)), draw(st.sampled_from([1, 3]))
        return Frame(seq=seq, stamp_ns=stamp, camera=draw(names), width=w, height=h, channels=c,
                     encoding="rgb8" if c == 3 else "mono8", data=draw(st.binary(min_size=h * w * c, max_size=h * w * c)))
    if kind == "JointCommand":
        return JointCommand(seq=seq, stamp_ns=stamp, robot=draw(names), session=draw(names), q=draw(joint_lists()))
    if kind == "JointState":
        n = draw(st.integers(1, 6))
        return JointState(seq=seq, stamp_ns=stamp, robot=draw(names), names=[f"j{i}" for i in range(n)],
                          q=draw(joint_lists(n)), target=draw(joint_lists(n)), applied_seq=draw(st.integers(-1, 99)),
                          settled=draw(st.booleans()), holding=draw(st.booleans()))
    if kind == "RobotInfo":
        n = draw(st.integers(1, 6))
        lo = draw(joint_lists(n))
        return RobotInfo(seq=seq, stamp_ns=stamp, robot=draw(names), model="m", dof=n, joint_names=[f"j{i}" for i in range(n)],
                         lower=lo, upper=[x + 1 for x in lo], max_step=[0.1] * n, task_joints=["j0"])
    if kind == "WorldState":
        return WorldState(seq=seq, stamp_ns=stamp, scene=SceneRef(robot="arm6", task=draw(names), seed=draw(st.integers(0, 99))),
                          sim_time=draw(st.floats(0, 1e4)), qpos=draw(joint_lists()), pixel_error=draw(st.floats(0, 1e3)))
    if kind == "RewardVector":
        return RewardVector(seq=seq, stamp_ns=stamp, cameras=["main"], seq_a=[1], seq_b=[2], r=draw(joint_lists()))
    if kind == "RewardPairQuery":
        return RewardPairQuery(seq=seq, stamp_ns=stamp, cameras=["main", "side"], seq_a=[1, 3], seq_b=[2, 4])
    if kind == "RewardPairReply":
        lo = draw(u63)
        missing = draw(st.dictionaries(names, st.lists(st.integers(-(2**63), 2**63 - 1), min_size=1, max_size=8), max_size=4))
        held = {cam: HeldFrames(lo=lo, hi=lo + draw(st.integers(0, 64))) for cam in missing if draw(st.booleans())}
        return RewardPairReply(seq=seq, stamp_ns=stamp, ok=draw(st.booleans()), r=draw(joint_lists()),
                               error=draw(st.text(max_size=20)), missing=missing, held=held)
    if kind == "ControllerStatus":
        phase = draw(st.sampled_from(["idle", "servoing", "done"]))
        summary = None if phase != "done" else ServoSummary(
            stop_reason="converged", steps=draw(st.integers(0, 99)), moves=draw(st.integers(0, 99)), j0_moves=4,
            j0_time_s=draw(st.floats(0, 1e3)), reestimates=0, wall_s=draw(st.floats(0, 1e3)),
            move_kinds={"probe": 4, "step": 2}, time_to_success_s=draw(st.none() | st.floats(0, 1e3)),
            pixel_error=draw(st.none() | st.floats(0, 1e3)),
            timings={"command": SectionTiming(median_ms=draw(st.floats(0, 1e3)), p99_ms=1e3, n=draw(st.integers(0, 99)))})
        return ControllerStatus(seq=seq, stamp_ns=stamp, phase=phase, step=draw(st.integers(0, 1000)),
                                J=[draw(joint_lists(3))], dq=draw(joint_lists(3)), summary=summary)
    if kind == "SimReset":
        return SimReset(seq=seq, stamp_ns=stamp, seed=draw(st.integers(0, 2**31 - 1)))
    if kind == "Health":
        key, n = draw(st.text(max_size=30)), draw(st.integers(0, 2**40))
        return Health(seq=seq, stamp_ns=stamp, service=draw(names), ident=draw(names), received={key: n},
                      rejected=[KeyCount(key=key, reason=draw(names), count=n)], queues={draw(names): 3},
                      last_error=draw(st.text(max_size=20)))
    return ServoGoal(seq=seq, stamp_ns=stamp, action=draw(st.sampled_from(["start", "stop", "hold"])))


@settings(max_examples=400, suppress_health_check=[HealthCheck.too_slow])
@given(messages())
def test_every_model_round_trips(msg):
    back = decode(encode(msg), type(msg))
    assert back.model_dump() == msg.model_dump()
    assert decode_any(encode(msg)).model_dump() == msg.model_dump()


def test_all_message_types_are_covered():
    assert set(MESSAGE_TYPES) == {
        "Frame", "JointCommand", "JointState", "RobotInfo", "WorldState", "RewardVector",
        "RewardPairQuery", "RewardPairReply", "ControllerStatus", "ServoGoal", "SimReset", "Health",
    }


def test_a_pair_reply_says_what_is_held_in_bounds_and_one_without_it_still_decodes():
    body = msgpack.unpackb(encode(RewardPairReply(ok=False, error="frame 9 unknown", missing={"main": [9]},
                                                  held={"main": HeldFrames(lo=1, hi=8)})))
    assert decode(msgpack.packb(body), RewardPairReply).held["main"] == HeldFrames(lo=1, hi=8)
    old = {k: v for k, v in body.items() if k not in ("missing", "held")}  # a service from before the fields
    reply = decode(msgpack.packb(old), RewardPairReply)
    assert reply.missing == {} and reply.held == {} and reply.error == "frame 9 unknown"
    for held, field in (({"lo": 9, "hi": 2}, "held.main"), ({"lo": -1, "hi": 2}, "held.main.lo"),
                        ({"lo": 1, "hi": 2**64 - 1}, "held.main.hi"), ({"lo": 1, "hi": 2, "x": 1}, "held.main.x"),
                        ({"lo": True, "hi": 2}, "held.main.lo")):
        with pytest.raises(SchemaError) as exc:
            decode(msgpack.packb({**body, "held": {"main": held}}), RewardPairReply)
        assert exc.value.field == field
    for missing in ({"main": []}, {"main": list(range(9))}, {f"c{i}": [1] for i in range(5)}, {"a b": [1]}):
        with pytest.raises(SchemaError, match="missing"):
            decode(msgpack.packb({**body, "missing": missing}), RewardPairReply)


def test_frame_from_array_round_trips_without_copy_on_decode():
    img = np.arange(20 * 30 * 3, dtype=np.uint8).reshape(20, 30, 3)
    payload = encode_frame("main", img, seq=7, world_seq=3)
    frame = decode(payload, Frame)
    assert (frame.image() == img).all() and frame.seq == 7 and frame.world_seq == 3
    assert isinstance(frame.data, memoryview)  # zero-copy view into the payload
    # a generic msgpack reader sees a plain map, and the pydantic path agrees
    body = msgpack.unpackb(payload)
    assert body["data"] == img.tobytes() and body["_t"] == "Frame"
    gray = encode_frame("main", img[:, :, 0], seq=1)
    assert decode(gray, Frame).image().shape == (20, 30, 1)
    assert not frame.carrier_hidden and "carrier_hidden" not in body  # only cameras that hide say so
    hidden = decode(encode_frame("main", img, seq=8, carrier_hidden=True), Frame)
    assert hidden.carrier_hidden and (hidden.image() == img).all()
    scene = decode(encode_frame("main", img, seq=9, carrier_hidden=True, scene_hidden=True), Frame)
    assert scene.scene_hidden and scene.carrier_hidden and not hidden.scene_hidden
    with pytest.raises(SchemaError, match="carrier_hidden must be set"):  # a scene hidden behind a shown robot
        decode(encode_frame("main", img, seq=10, scene_hidden=True), Frame)


def _frame_body(**over):
    body = {"_v": 1, "_t": "Frame", "seq": 1, "stamp_ns": 1, "camera": "main", "width": 2, "height": 2,
            "channels": 3, "encoding": "rgb8", "world_seq": -1, "capture_ns": 0, "data": bytes(12)}
    body.update(over)
    return msgpack.packb(body)


@pytest.mark.parametrize(
    "payload, field, reason",
    [
        (_frame_body(data=bytes(11)), "", "pixel buffer has 11 bytes"),
        (_frame_body(width="2"), "width", "integer"),
        (_frame_body(extra=1), "extra", "Extra inputs"),
        (_frame_body(_v=99), "_v", "unknown schema version 99"),
        (_frame_body(_v=True), "_v", "unknown schema version True"),  # True == 1 in Python, not in the JSON Schema
        (_frame_body(_v=1.0), "_v", "unknown schema version 1.0"),
        (_frame_body(_t="JointState"), "_t", "where Frame was expected"),
        (_frame_body()[:-3], None, "malformed or truncated"),
        (b"\x93\x01\x02\x03", None, "expected a msgpack map"),
    ],
)
def test_bad_frames_name_field_and_reason(payload, field, reason):
    with pytest.raises(SchemaError) as err:
        decode(payload, Frame, key="eyehand/r/camera/main/frame")
    assert reason in str(err.value)
    assert err.value.key == "eyehand/r/camera/main/frame"
    if field:
        assert err.value.field == field


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_floats_rejected(bad):
    body = {"_v": 1, "_t": "JointCommand", "seq": 1, "stamp_ns": 1, "robot": "arm", "session": "s", "q": [0.0, bad]}
    with pytest.raises(SchemaError) as err:
        decode(msgpack.packb(body), JointCommand)
    assert err.value.field == "q.1" and "finite" in err.value.reason


def test_bool_schema_version_rejected_on_the_zero_copy_frame_path_too():
    payload = bytearray(encode_frame("main", np.zeros((2, 2, 3), np.uint8), seq=1))
    at = payload.index(b"\xa2_v\x01")
    payload[at + 3] = 0xC3  # msgpack true
    with pytest.raises(SchemaError, match="unknown schema version True"):
        decode(bytes(payload), Frame)


def test_oversized_payload_rejected_before_parsing():
    with pytest.raises(SchemaError, match="exceeds"):
        decode(b"\x00" * (MAX_PAYLOAD + 1), JointCommand)


def test_a_done_status_carries_its_summary_typed():
    s = ServoSummary(stop_reason="converged", steps=3, moves=9, j0_moves=4, j0_time_s=1.5, reestimates=0, wall_s=2.0,
                     move_kinds={"probe": 4, "step": 3, "return": 2}, pixel_error=4.0, error_3d_m=0.004,
                     timings={"command": SectionTiming(median_ms=3.0, p99_ms=9.0, n=9)})
    back = decode(encode(ControllerStatus(phase="done", summary=s)), ControllerStatus)
    assert back.summary == s and back.summary.timings["command"].p99_ms == 9.0
    body = msgpack.unpackb(encode(ControllerStatus(phase="done", summary=s)))
    body["summary"]["pixel_error"] = -1.0  # a summary is checked like every other field
    with pytest.raises(SchemaError) as err:
        decode(msgpack.packb(body), ControllerStatus)
    assert err.value.field == "summary.pixel_error"


def test_lengths_are_cross_checked():
    with pytest.raises(Exception, match="lengths differ"):
        JointState(robot="a", names=["j1", "j2"], q=[0.0], target=[0.0])
    with pytest.raises(Exception, match="dof is 2"):
        RobotInfo(robot="a", model="m", dof=2, joint_names=["a"], lower=[0, 0], upper=[1, 1], max_step=[1, 1])


def test_ten_thousand_random_and_mutated_payloads_raise_only_schema_error():
    rng = np.random.default_rng(1)
    seeds = [
        encode(JointCommand(session="test", robot="arm6", q=[0.1, 0.2, 0.3])),
        encode(ControllerStatus(phase="servoing", J=[[1.0, 2.0]], dq=[0.1])),
        encode(RewardPairQuery(cameras=["main"], seq_a=[1], seq_b=[2])),
        encode_frame("main", np.zeros((4, 4, 3), np.uint8), seq=1),
        encode(WorldState(scene=SceneRef(robot="arm6", task="stack_blocks"), sim_time=1.0, qpos=[0.0] * 9)),
    ]
    classes = [JointCommand, ControllerStatus, RewardPairQuery, Frame, WorldState]
    accepted = 0
    for i in range(10_000):
        k = i % len(seeds)
        data = bytearray(seeds[k])
        mode = i % 4
        if mode == 0:
            data = bytearray(rng.integers(0, 256, rng.integers(0, 64), dtype=np.uint8).tobytes())
        elif mode == 1:
            for _ in range(rng.integers(1, 6)):
                data[rng.integers(0, len(data))] = rng.integers(0, 256)
        elif mode == 2:
            data = data[: rng.integers(0, len(data))]
        else:
            pos = rng.integers(0, len(data))
            data[pos:pos] = rng.integers(0, 256, rng.integers(1, 8), dtype=np.uint8).tobytes()
        try:
            decode(bytes(data), classes[k])
            accepted += 1
        except SchemaError:
            pass
    assert accepted < 10_000  # the mutations did reach the validators


@settings(max_examples=1000)
@given(st.binary(max_size=200), st.sampled_from(sorted(MESSAGE_TYPES)))
def test_arbitrary_bytes_raise_only_schema_error(data, type_name):
    try:
        decode(data, MESSAGE_TYPES[type_name])
    except SchemaError:
        pass
