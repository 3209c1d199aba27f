"""Signed controller sessions: a session id that is a public key, and commands signed by its key.

A controller run makes an Ed25519 key; its session id is ``k.`` and the public key (base64url).
Every command it sends carries a signature over the fields that decide what the robot does
(robot, session, seq, stamp, targets). The robot checks any command whose session has that form
against the key the session names, so a peer that reads a session id off the bus cannot send
commands under it: it would need the private key, which never leaves the controller.

What this does not stop (docs/safety.md): a peer with a session of its own still takes over a robot
whose controller has gone quiet for the handover time (that is how a restarted controller takes
over), and a captured command replays only inside its own stamp order and staleness limit.
Sessions in any other form are unsigned and accepted as before (scripts, tests, older tools).
"""

from __future__ import annotations

import base64
import binascii

import msgpack
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from .messages import JointCommand

PREFIX = "k."
_DOMAIN = b"eyehand/JointCommand/1"  # a signature for a command is no signature for anything else
SIG_BYTES = 64


def signed_bytes(robot: str, session: str, seq: int, stamp_ns: int, q) -> bytes:
    """What a command's signature covers, one canonical encoding (float64 targets)."""
    return msgpack.packb([_DOMAIN, robot, session, int(seq), int(stamp_ns), [float(x) for x in q]])


def is_signed_session(session: str) -> bool:
    return session.startswith(PREFIX)


class BadSignature(ValueError):
    """A command under a signed session whose signature is missing or is not its key's."""


def _public_key(session: str) -> Ed25519PublicKey:
    text = session[len(PREFIX):]
    try:
        raw = base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))
        if len(raw) != 32:
            raise ValueError(f"{len(raw)} bytes")
        return Ed25519PublicKey.from_public_bytes(raw)
    except (ValueError, binascii.Error) as exc:
        raise BadSignature(f"session {session!r} names no Ed25519 public key ({exc})") from None


def check_signature(robot: str, session: str, seq: int, stamp_ns: int, q, sig: bytes) -> None:
    """Raises BadSignature unless `sig` is the session key's signature of these fields.
    Unsigned sessions (not ``k.``) pass: they carry no claim to check."""
    if not is_signed_session(session):
        return
    if len(sig) != SIG_BYTES:
        raise BadSignature(f"command {seq} of signed session {session!r} carries {len(sig)} signature bytes, "
                           f"not {SIG_BYTES}")
    try:
        _public_key(session).verify(sig, signed_bytes(robot, session, seq, stamp_ns, q))
    except InvalidSignature:
        raise BadSignature(f"command {seq} is not signed by the key of session {session!r}: "
                           "forged, or changed on the way") from None


class SessionKey:
    """One controller run's signing key; `session` is the id its commands carry."""

    def __init__(self) -> None:
        self._key = Ed25519PrivateKey.generate()
        raw = self._key.public_key().public_bytes_raw()
        self.session = PREFIX + base64.urlsafe_b64encode(raw).rstrip(b"=").decode()

    def sign(self, cmd: JointCommand) -> None:
        """Sign `cmd` in place (after its seq and stamp are set: a Publisher's seal)."""
        if cmd.session != self.session:
            raise ValueError(f"command of session {cmd.session!r} given to the key of {self.session!r}")
        cmd.sig = self._key.sign(signed_bytes(cmd.robot, cmd.session, cmd.seq, cmd.stamp_ns, cmd.q))
