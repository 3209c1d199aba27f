"""The command gate alone, with a fake clock: stamps, sessions, order, repeats, watchdog."""

import numpy as np
import pytest

from services.robot_sim.safety import CommandGate, CommandRejected

S = 1_000_000_000  # ns


class Clock:
    def __init__(self):
        self.ns = 1000 * S

    def __call__(self) -> int:
        return self.ns


@pytest.fixture
def gate():
    clock = Clock()
    g = CommandGate("arm6", [-1.0, -1.0], [1.0, 1.0], max_step=0.5, max_age_s=2.0, watchdog_s=0.5, clock_ns=clock,
                    handover_s=1.0, max_skew_s=0.5)
    g.clock = clock
    return g


def send(gate, q=(0.1, 0.1), seq=1, session="ctl", stamp=None, robot="arm6"):
    stamp = gate.clock.ns if stamp is None else stamp
    return gate.admit(robot, session, list(q), seq, stamp, np.zeros(2))


def refused(gate, reason, **kw):
    with pytest.raises(CommandRejected) as err:
        send(gate, **kw)
    assert err.value.reason == reason, str(err.value)
    return str(err.value)


def test_no_stamp_and_future_stamps_are_refused(gate):
    assert "carries no stamp" in refused(gate, "no_stamp", stamp=0)
    assert "in the future" in refused(gate, "future", stamp=gate.clock.ns + 3600 * S)
    assert "stale" in refused(gate, "stale", stamp=gate.clock.ns - 3 * S)
    assert send(gate, stamp=gate.clock.ns + S // 4).target.tolist() == [0.1, 0.1]  # within the skew tolerance
    assert gate.rejections == {"no_stamp": 1, "future": 1, "stale": 1} and gate.rejected == 3


def test_a_command_for_another_robot_is_refused(gate):
    assert "for robot 'gantry3', this is 'arm6'" in refused(gate, "wrong_robot", robot="gantry3")
    assert gate.last_accept_ns is None  # nothing moved


def test_a_huge_seq_does_not_lock_out_the_controller(gate):
    send(gate, seq=1, session="ctl")
    gate.clock.ns += S // 10
    # a peer forging the controller's own session with the largest seq: accepted (any peer may command
    # on an open bus) but it orders nothing: the controller's next command still goes through
    send(gate, seq=2**63 - 1, session="ctl", q=(0.3, 0.3))
    gate.clock.ns += S // 10
    assert send(gate, seq=2, session="ctl").target.tolist() == [0.1, 0.1]
    # the same from a session of its own: refused while the controller is active
    assert "obeys session 'ctl'" in refused(gate, "other_session", seq=2**63 - 1, session="evil")
    gate.clock.ns += S // 10
    assert send(gate, seq=3, session="ctl").target.tolist() == [0.1, 0.1]


def test_replayed_or_reordered_commands_are_refused(gate):
    first = gate.clock.ns
    send(gate, seq=5)
    gate.clock.ns += S // 10
    send(gate, seq=6, q=(0.2, 0.2))
    assert "replayed or reordered" in refused(gate, "out_of_order", seq=5, stamp=first)


def test_another_session_takes_over_only_after_the_owner_went_quiet(gate):
    send(gate, seq=1, session="old")
    gate.clock.ns += S // 2
    refused(gate, "other_session", seq=1, session="new")
    gate.clock.ns += S // 2 + 1  # the old session has been silent for just over handover_s
    assert send(gate, seq=1, session="new").target.tolist() == [0.1, 0.1]
    assert gate.session == "new"
    refused(gate, "other_session", seq=99, session="old")  # and now the old one waits its turn
    gate.release()  # a reset frees the robot at once
    send(gate, seq=100, session="old")


def test_a_repeat_renews_the_watchdog_and_moves_nothing(gate):
    send(gate, seq=1, q=(0.4, 0.4))
    gate.clock.ns += 4 * S // 10
    assert not gate.stale()
    again = send(gate, seq=1, q=(0.4, 0.4))
    assert again.repeat
    gate.clock.ns += 4 * S // 10  # 0.8 s after the command, 0.4 s after its repeat
    assert not gate.stale()
    gate.clock.ns += 2 * S // 10
    assert gate.stale()  # no repeat for 0.6 s: the controller is gone, hold
    assert "other targets" in refused(gate, "bad_repeat", seq=1, q=(0.9, 0.9))


def test_a_signed_session_moves_the_robot_only_with_its_keys_signature(gate):
    from schemas import JointCommand
    from schemas.signing import SessionKey

    key = SessionKey()
    cmd = JointCommand(robot="arm6", session=key.session, q=[0.1, 0.1], seq=1, stamp_ns=gate.clock.ns)
    key.sign(cmd)
    assert gate.admit("arm6", key.session, cmd.q, 1, cmd.stamp_ns, np.zeros(2), cmd.sig).target.tolist() == [0.1, 0.1]
    gate.clock.ns += S // 10
    # a peer that copied the session id: no signature, then the real one on other targets
    assert "0 signature bytes" in refused(gate, "bad_signature", session=key.session, seq=2, q=(0.4, 0.4))
    with pytest.raises(CommandRejected) as err:
        gate.admit("arm6", key.session, [0.4, 0.4], 1, gate.clock.ns, np.zeros(2), cmd.sig)
    assert err.value.reason == "bad_signature"
    assert gate.last_q.tolist() == [0.1, 0.1] and gate.rejections == {"bad_signature": 2}
