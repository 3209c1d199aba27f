"""Signed sessions: what a signature covers, and what a forger who copies a session id gets."""

import time

import pytest

from schemas import JointCommand, decode, encode
from schemas.signing import BadSignature, SessionKey, check_signature, is_signed_session


def signed(key: SessionKey, q=(0.1, 0.2, 0.3), seq: int = 5) -> JointCommand:
    cmd = JointCommand(robot="arm6", session=key.session, q=list(q), seq=seq, stamp_ns=time.time_ns())
    key.sign(cmd)
    return cmd


def check(cmd: JointCommand) -> None:
    check_signature(cmd.robot, cmd.session, cmd.seq, cmd.stamp_ns, cmd.q, cmd.sig)


def test_a_signed_command_checks_after_the_wire_and_its_session_is_a_valid_name():
    key = SessionKey()
    cmd = signed(key)
    assert is_signed_session(key.session) and len(cmd.sig) == 64
    check(decode(encode(cmd), JointCommand))  # the robot sees the decoded message


@pytest.mark.parametrize("change", [{"q": [0.1, 0.2, 0.31]}, {"seq": 6}, {"stamp_ns": 1}, {"robot": "gantry3"}])
def test_any_changed_field_breaks_the_signature(change):
    cmd = signed(SessionKey()).model_copy(update=change)
    with pytest.raises(BadSignature, match="not signed by the key"):
        check(cmd)


def test_a_copied_session_without_its_key_is_refused():
    victim, forger = SessionKey(), SessionKey()
    unsigned = JointCommand(robot="arm6", session=victim.session, q=[0.0, 0.0, 0.0], seq=1, stamp_ns=time.time_ns())
    with pytest.raises(BadSignature, match="0 signature bytes"):
        check(unsigned)
    with pytest.raises(ValueError, match="given to the key"):
        forger.sign(unsigned)  # our own key refuses to sign for another session
    other = signed(forger)
    stolen = unsigned.model_copy(update={"sig": other.sig})  # a real signature, of another session's command
    with pytest.raises(BadSignature, match="not signed by the key"):
        check(stolen)


def test_unsigned_sessions_pass_and_a_signed_form_without_a_key_is_refused():
    check(JointCommand(robot="arm6", session="script", q=[0.0], seq=1, stamp_ns=1))
    with pytest.raises(BadSignature, match="names no Ed25519 public key"):
        check(JointCommand(robot="arm6", session="k.abc", q=[0.0], seq=1, stamp_ns=1, sig=b"x" * 64))
