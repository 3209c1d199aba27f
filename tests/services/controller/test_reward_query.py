"""The controller's pair query asks again on `busy` and captures again a frame the reward service
never received: a dropped one within its reward timeout, while the service's frames stall within
its frame timeout (a fake bus: the replies are scripted)."""

import threading

import numpy as np
import pytest

from schemas import Frame, RewardPairReply, encode_frame
from schemas.codec import decode
from services.bus import RemoteError
from services.controller.config import ControllerSettings
from services.controller.node import RECAPTURES, BusRig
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


def test_busy_past_the_timeout_is_an_error():
    rig, bus = rig_with([RemoteError("reward/pair: busy: full")] * 1000, timeout_s=0.2)
    with pytest.raises(ServoError, match="busy"):
        rig.reward(Capture([4]), Capture([10]))


def test_other_remote_errors_are_not_asked_again():
    rig, bus = rig_with([RemoteError("reward/pair: SchemaError: bad")])
    with pytest.raises(ServoError, match="SchemaError"):
        rig.reward(Capture([4]), Capture([10]))
    assert len(bus.asked) == 1


def test_a_frame_the_service_never_received_is_captured_again_and_the_servo_goes_on_with_it():
    missing = RewardPairReply(ok=False, error="camera main: frame 10 unknown, buffer holds 1..12", model="m")
    rig, bus = rig_with([missing, OK])
    b = Capture([10])
    assert rig.reward(Capture([4]), b).tolist() == [0.5]
    assert b.seqs == [11]  # the capture scored, in place of the lost one
    assert bus.asked == [([4], [10]), ([4], [11])]


def test_the_first_capture_scored_against_itself_is_captured_again_too():
    missing = RewardPairReply(ok=False, error="camera main: frame 10 unknown, buffer holds 1..12", model="m")
    rig, bus = rig_with([missing, OK])
    first = Capture([10])
    rig.reward(first, first)
    assert bus.asked == [([10], [10]), ([11], [11])]


def test_a_lost_frame_of_a_cannot_be_captured_again_and_recaptures_are_bounded():
    lost_a = RewardPairReply(ok=False, error="camera main: frame 4 unknown, buffer holds 1..12", model="m")
    rig, bus = rig_with([lost_a])
    with pytest.raises(ServoError, match="frame 4 unknown"):
        rig.reward(Capture([4]), Capture([10]))
    assert len(bus.asked) == 1

    always = [RewardPairReply(ok=False, error=f"camera main: frame {s} unknown", model="m") for s in range(10, 20)]
    rig, bus = rig_with(always)
    with pytest.raises(ServoError, match="unknown"):
        rig.reward(Capture([4]), Capture([10]))
    assert len(bus.asked) == RECAPTURES + 1


def behind(seq: int, newest: int = 9) -> RewardPairReply:
    return RewardPairReply(ok=False, error=f"camera main: frame {seq} unknown, buffer holds 1..{newest}", model="m")


def test_a_service_whose_frames_stall_is_waited_for_past_the_recaptures_of_a_dropped_frame():
    """Frames newer than all the service holds are late, not lost (a frozen peer once stalled the
    camera's link to the reward service for seconds): the servo goes on once they come."""
    stalled = [behind(s) for s in range(10, 10 + 3 * RECAPTURES)]
    rig, bus = rig_with([*stalled, OK])
    b = Capture([10])
    assert rig.reward(Capture([4]), b).tolist() == [0.5]
    assert len(bus.asked) == len(stalled) + 1 and b.seqs == [10 + len(stalled)]

    rig, bus = rig_with([RewardPairReply(ok=False, error="camera main: frame 10 unknown, no frames received yet",
                                         model="m"), OK])
    first = Capture([10])
    assert rig.reward(first, first).tolist() == [0.5]


def test_a_stall_past_the_frame_timeout_is_an_error_and_a_dropped_frame_is_not_a_stall():
    rig, bus = rig_with([behind(s) for s in range(10, 100_000)], frame_timeout_s=0.3)
    with pytest.raises(ServoError, match="frame .* unknown, buffer holds 1..9"):
        rig.reward(Capture([4]), Capture([10]))
    # the service holds newer frames than the one it lacks: dropped, captured again RECAPTURES times
    rig, bus = rig_with([behind(s, newest=s + 5) for s in range(10, 100)])
    with pytest.raises(ServoError, match="unknown"):
        rig.reward(Capture([4]), Capture([10]))
    assert len(bus.asked) == RECAPTURES + 1
