"""The controller's pair query asks again on `busy` and captures again a frame the reward service
never received: a dropped one within its reward timeout, while the service's frames stall within
its frame timeout (a fake bus: the replies are scripted). Late and dropped are told apart by the
reply's `missing` and `held`, never by its text; a reply without them, or with nonsense in them,
is taken for a dropped frame."""

import logging
import threading

import msgpack
import numpy as np
import pytest

from schemas import Frame, HeldFrames, RewardPairReply, SchemaError, encode, encode_frame
from schemas.codec import decode
from services.bus import RemoteError
from services.controller.config import ControllerSettings
from services.controller.node import RECAPTURES, BusRig, FrameNotHeld
from services.controller.servo import Capture, ServoError


class ScriptedBus:
    rig = "t"

    def __init__(self, rig: "BusRig", replies):
        self.replies, self.asked, self.busrig = list(replies), [], rig

    def query(self, key, request, reply_cls, timeout):
        self.asked.append((list(request.seq_a), list(request.seq_b)))
        self.busrig.new_frame()  # the camera streams on
        reply = self.replies.pop(0)
        if isinstance(reply, Exception):
            raise reply
        return reply


def frame(seq: int) -> Frame:
    img = np.zeros((4, 4, 3), np.uint8)
    return decode(encode_frame("main", img, seq=seq, world_seq=1), Frame)


def rig_with(replies, timeout_s=5.0, frame_timeout_s=30.0) -> tuple[BusRig, ScriptedBus]:
    rig = BusRig.__new__(BusRig)
    rig.s = ControllerSettings(reward_timeout_s=timeout_s, frame_timeout_s=frame_timeout_s)
    rig.cond = threading.Condition()
    rig.alive = threading.Event()
    rig.alive.set()
    rig.missing_peers = list
    rig.state = type("State", (), {"world_seq": 1, "settled_ns": 0})()
    rig.frames = {"main": frame(10)}
    rig.new_frame = lambda: rig.frames.__setitem__("main", frame(rig.frames["main"].seq + 1))
    rig.bus = ScriptedBus(rig, replies)
    return rig, rig.bus


OK = RewardPairReply(ok=True, r=[0.5], model="m")


def test_busy_replies_are_asked_again_within_the_timeout():
    rig, bus = rig_with([RemoteError("reward/pair: busy: full"), RemoteError("reward/pair: busy: full"), OK])
    assert rig.reward(Capture([4]), Capture([10])).tolist() == [0.5]
    assert len(bus.asked) == 3


def test_the_object_share_of_a_reply_reaches_the_servos_out_of_view_check():
    from services.controller.servo import OutOfView, check_in_view

    rig, _ = rig_with([RewardPairReply(ok=True, r=[0.5], model="m", object_share={"main": 0.1}), OK])
    rig.reward(Capture([4]), Capture([10]))
    with pytest.raises(OutOfView, match="camera main shows 10% of the object"):
        check_in_view(rig, 0.25)
    rig.reward(Capture([4]), Capture([11]))  # a model that does not know its object: unknown, no stop
    assert rig.last_object_share == {"main": None}
    check_in_view(rig, 0.25)


def test_busy_past_the_timeout_is_an_error():
    rig, bus = rig_with([RemoteError("reward/pair: busy: full")] * 1000, timeout_s=0.2)
    with pytest.raises(ServoError, match="busy"):
        rig.reward(Capture([4]), Capture([10]))


def test_other_remote_errors_are_not_asked_again():
    rig, bus = rig_with([RemoteError("reward/pair: SchemaError: bad")])
    with pytest.raises(ServoError, match="SchemaError"):
        rig.reward(Capture([4]), Capture([10]))
    assert len(bus.asked) == 1


def lacks(seq: int, lo: int | None = 1, hi: int = 12, error: str = "frame not held") -> RewardPairReply:
    """A refusal for frame `seq` of camera main while the service holds lo..hi (lo None: nothing yet)."""
    held = {} if lo is None else {"main": HeldFrames(lo=lo, hi=hi)}
    return RewardPairReply(ok=False, error=error, model="m", missing={"main": [seq]}, held=held)


def test_a_frame_the_service_never_received_is_captured_again_and_the_servo_goes_on_with_it():
    rig, bus = rig_with([lacks(10), OK])
    b = Capture([10])
    assert rig.reward(Capture([4]), b).tolist() == [0.5]
    assert b.seqs == [11]  # the capture scored, in place of the lost one
    assert bus.asked == [([4], [10]), ([4], [11])]


def test_the_first_capture_scored_against_itself_is_captured_again_too():
    rig, bus = rig_with([lacks(10), OK])
    first = Capture([10])
    rig.reward(first, first)
    assert bus.asked == [([10], [10]), ([11], [11])]


def test_a_lost_frame_of_a_cannot_be_captured_again_and_recaptures_are_bounded():
    rig, bus = rig_with([lacks(4, error="camera main: frame 4 unknown")])
    with pytest.raises(FrameNotHeld, match="frame 4 unknown"):
        rig.reward(Capture([4]), Capture([10]))
    assert len(bus.asked) == 1

    rig, bus = rig_with([lacks(s, hi=s + 2, error=f"frame {s} unknown") for s in range(10, 20)])
    with pytest.raises(FrameNotHeld, match="unknown"):
        rig.reward(Capture([4]), Capture([10]))
    assert len(bus.asked) == RECAPTURES + 1


def behind(seq: int, newest: int = 9) -> RewardPairReply:
    return lacks(seq, hi=newest, error=f"camera main: frame {seq} unknown, buffer holds 1..{newest}")


def test_a_service_whose_frames_stall_is_waited_for_past_the_recaptures_of_a_dropped_frame():
    """Frames newer than all the service holds are late, not lost (a frozen peer once stalled the
    camera's link to the reward service for seconds): the servo goes on once they come."""
    stalled = [behind(s) for s in range(10, 10 + 3 * RECAPTURES)]
    rig, bus = rig_with([*stalled, OK])
    b = Capture([10])
    assert rig.reward(Capture([4]), b).tolist() == [0.5]
    assert len(bus.asked) == len(stalled) + 1 and b.seqs == [10 + len(stalled)]

    rig, bus = rig_with([lacks(s, lo=None) for s in range(10, 10 + 3 * RECAPTURES)] + [OK])  # no frame yet
    first = Capture([10])
    assert rig.reward(first, first).tolist() == [0.5]
    assert len(bus.asked) == 3 * RECAPTURES + 1


def test_a_stall_past_the_frame_timeout_is_an_error_and_a_dropped_frame_is_not_a_stall():
    rig, bus = rig_with([behind(s) for s in range(10, 100_000)], frame_timeout_s=0.3)
    with pytest.raises(FrameNotHeld, match="frame .* unknown, buffer holds 1..9"):
        rig.reward(Capture([4]), Capture([10]))
    # the service holds newer frames than the one it lacks: dropped, captured again RECAPTURES times
    rig, bus = rig_with([behind(s, newest=s + 5) for s in range(10, 100)])
    with pytest.raises(FrameNotHeld, match="unknown"):
        rig.reward(Capture([4]), Capture([10]))
    assert len(bus.asked) == RECAPTURES + 1


def test_the_text_of_a_refusal_is_not_read():
    """The error says "no frames received yet" (late, by the old text), the fields say the service
    holds newer frames: dropped, captured again RECAPTURES times, not waited for."""
    text = "camera main: frame {} unknown, no frames received yet"
    rig, bus = rig_with([lacks(s, hi=s + 5, error=text.format(s)) for s in range(10, 100)])
    with pytest.raises(FrameNotHeld):
        rig.reward(Capture([4]), Capture([10]))
    assert len(bus.asked) == RECAPTURES + 1


def hostile(body: dict) -> SchemaError:
    """The error our decoder raises for a reply with `body`'s fields in place of a good refusal's."""
    packed = msgpack.unpackb(encode(lacks(10)))
    try:
        decode(msgpack.packb({**packed, **body}), RewardPairReply)
    except SchemaError as exc:
        return exc
    raise AssertionError(f"{body} decodes")


@pytest.mark.parametrize("reply", [
    RewardPairReply(ok=False, error="camera main: frame 10 unknown, no frames received yet", model="old"),
    RewardPairReply(ok=False, error="task function returned a non-finite reward", model="m"),
    lacks(999),  # a frame the pair does not have
    RewardPairReply(ok=False, error="x", missing={"top": [10]}),  # a camera the pair does not have
    hostile({"held": {"main": {"lo": 9, "hi": 2}}}),
    hostile({"held": {"main": {"lo": -5, "hi": 2}}}),
    hostile({"held": {"main": {"lo": 1, "hi": 2**64 - 1}}}),
    hostile({"missing": {"main": list(range(100))}}),
    hostile({"missing": {"main": "10"}}),
    hostile({"missing": {f"c{i}": [10] for i in range(50)}}),
    hostile({"held": [1, 9]}),
], ids=["old", "other", "foreign_seq", "foreign_camera", "lo_after_hi", "negative", "huge", "long", "wrong_type",
        "many", "list"])
def test_an_old_or_hostile_reply_is_taken_for_a_dropped_frame_and_said(reply, caplog):
    rig, bus = rig_with([reply] * (RECAPTURES + 1))
    with caplog.at_level(logging.WARNING, "eyehand.controller"), pytest.raises(ServoError) as raised:
        rig.reward(Capture([4]), Capture([10]))
    assert len(bus.asked) == RECAPTURES + 1  # bounded, not waited for as late frames would be
    assert not isinstance(raised.value, FrameNotHeld)
    said = [r.getMessage() for r in caplog.records if "taken for a dropped frame" in r.getMessage()]
    assert len(said) == RECAPTURES, caplog.text
    assert ("does not decode" in said[0]) == isinstance(reply, SchemaError)

    rig, bus = rig_with([reply, OK])  # and the servo goes on when the next one is answered
    assert rig.reward(Capture([4]), Capture([10])).tolist() == [0.5]


def test_a_huge_range_that_decodes_is_a_dropped_frame_not_a_wait():
    rig, bus = rig_with([lacks(s, lo=0, hi=2**63 - 1) for s in range(10, 100)])
    with pytest.raises(FrameNotHeld):
        rig.reward(Capture([4]), Capture([10]))
    assert len(bus.asked) == RECAPTURES + 1
