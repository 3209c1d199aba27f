"""The robot's command gate: what a command must be to move the robot, pure and clock-injected.

The rules are documented for users in docs/safety.md.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from schemas.signing import BadSignature, check_signature


class CommandRejected(ValueError):
    """A joint command was refused; the message says why (the robot does not move)."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason  # a short name, counted per reason (health, tests)


@dataclass
class Gated:
    target: np.ndarray  # after clamping to limits and max step
    clamped: bool
    repeat: bool = False  # the last command sent again: its validity renewed, nothing else changes


class CommandGate:
    """Validates, orders and clamps joint commands; tracks staleness for the watchdog.

    - a command for another robot, a wrong joint count or NaN/inf: refused (the schema already
      refuses non-finite floats; the gate checks again because in-process callers skip the wire);
    - no stamp (0), stamped longer than `max_age_s` ago, or more than `max_skew_s` in the future:
      refused (a clock may run a little ahead of ours, an hour is no clock skew);
    - a signed session's command (schemas/signing.py) must carry its key's signature: a peer
      that copies the session id off the bus cannot command under it;
    - one session commands the robot at a time. Another session takes over only after the
      current one sent nothing for `handover_s` (or after a reset), so a second controller cannot
      interleave its commands with the one driving the robot;
    - a session's commands are ordered by their stamps, not their seqs: a replayed or reordered
      command is refused, and a peer that forges the session cannot lock it out for longer than
      `max_skew_s` (a forged huge seq, which a seq order would keep ahead for ever, is just a name);
    - the owner's last command sent again (same seq and q, a later stamp) is a repeat: it renews
      the watchdog and moves nothing;
    - every accepted target is clamped to the joint limits and to `max_step` per joint from
      the current target; `clamped` says whether that changed it.
    """

    def __init__(self, robot: str, lower, upper, max_step: float, max_age_s: float, watchdog_s: float,
                 clock_ns: Callable[[], int], handover_s: float = 1.0, max_skew_s: float = 0.5):
        self.robot = robot
        self.lower = np.asarray(lower, float)
        self.upper = np.asarray(upper, float)
        self.max_step = max_step
        self.max_age_ns = int(max_age_s * 1e9)
        self.max_skew_ns = int(max_skew_s * 1e9)
        self.watchdog_ns = int(watchdog_s * 1e9)
        self.handover_ns = int(handover_s * 1e9)
        self.clock_ns = clock_ns
        self.rejections: Counter[str] = Counter()
        self.release()

    def release(self) -> None:
        """No owner and no motion before the next valid command (start, reset)."""
        self.session = ""
        self.last_seq = -1
        self.last_stamp_ns = 0
        self.last_q: np.ndarray | None = None  # the owner's last command as sent (repeats must match it)
        self.last_accept_ns: int | None = None  # None: never moved (no motion before a valid command)

    @property
    def dof(self) -> int:
        return len(self.lower)

    @property
    def rejected(self) -> int:
        return sum(self.rejections.values())

    def admit(self, robot: str, session: str, q, seq: int, stamp_ns: int, current_target: np.ndarray,
              sig: bytes = b"") -> Gated:
        try:
            return self._admit(robot, session, q, seq, stamp_ns, current_target, sig)
        except CommandRejected as exc:
            self.rejections[exc.reason] += 1
            raise

    def _admit(self, robot: str, session: str, q, seq: int, stamp_ns: int, current_target: np.ndarray,
               sig: bytes) -> Gated:
        if robot != self.robot:
            raise CommandRejected("wrong_robot", f"command {seq} is for robot {robot!r}, this is {self.robot!r}")
        arr = np.asarray(q, dtype=float)
        if arr.shape != (self.dof,):
            raise CommandRejected("wrong_dof", f"command {seq} has {arr.size} joint values, this robot has {self.dof}")
        if not np.all(np.isfinite(arr)):
            raise CommandRejected("non_finite", f"command {seq} holds NaN or inf: {arr.tolist()}")
        try:
            check_signature(robot, session, seq, stamp_ns, arr, sig)
        except BadSignature as exc:
            raise CommandRejected("bad_signature", str(exc)) from None
        now = self.clock_ns()
        if stamp_ns <= 0:
            raise CommandRejected("no_stamp", f"command {seq} carries no stamp (stamp_ns {stamp_ns}): its age is unknown")
        if now - stamp_ns > self.max_age_ns:
            raise CommandRejected("stale", f"command {seq} is stale: stamped {(now - stamp_ns) / 1e9:.2f} s ago "
                                           f"(limit {self.max_age_ns / 1e9:.2f} s)")
        if stamp_ns - now > self.max_skew_ns:
            raise CommandRejected("future", f"command {seq} is stamped {(stamp_ns - now) / 1e9:.2f} s in the future "
                                            f"(clock skew tolerance {self.max_skew_ns / 1e9:.2f} s)")
        if session == self.session:
            if stamp_ns <= self.last_stamp_ns:
                raise CommandRejected("out_of_order", f"command {seq} is stamped {(self.last_stamp_ns - stamp_ns) / 1e9:.3f} s "
                                                      f"before the last one applied ({self.last_seq}): replayed or reordered")
            if seq == self.last_seq:
                if not np.array_equal(arr, self.last_q):
                    raise CommandRejected("bad_repeat", f"command {seq} repeats the last seq with other targets")
                self.last_stamp_ns, self.last_accept_ns = stamp_ns, now
                return Gated(target=current_target, clamped=False, repeat=True)
        elif self.session and self.last_accept_ns is not None and now - self.last_accept_ns <= self.handover_ns:
            raise CommandRejected("other_session", f"command {seq} from session {session!r} refused: the robot obeys "
                                  f"session {self.session!r} (its last command {(now - self.last_accept_ns) / 1e9:.2f} s "
                                  f"ago; another session may take over after {self.handover_ns / 1e9:.2f} s without one)")
        stepped = current_target + np.clip(arr - current_target, -self.max_step, self.max_step)
        target = np.clip(stepped, self.lower, self.upper)
        self.session, self.last_seq, self.last_stamp_ns, self.last_q, self.last_accept_ns = session, seq, stamp_ns, arr, now
        return Gated(target=target, clamped=not np.allclose(target, arr, atol=1e-12))

    def stale(self) -> bool:
        """Watchdog: neither a command nor a repeat came for `watchdog_s` (hold position if still moving)."""
        return self.last_accept_ns is not None and self.clock_ns() - self.last_accept_ns > self.watchdog_ns
