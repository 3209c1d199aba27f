"""The robot's command gate: what a command must be to move the robot, pure and clock-injected."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


class CommandRejected(ValueError):
    """A joint command was refused; the message says why (the robot does not move)."""


@dataclass
class Gated:
    target: np.ndarray  # after clamping to limits and max step
    clamped: bool


class CommandGate:
    """Validates, orders and clamps joint commands; tracks staleness for the watchdog.

    - wrong joint count, NaN/inf: refused (the schema already refuses non-finite floats; the
      gate checks again because in-process callers skip the wire);
    - stamped longer than `max_age_s` ago, or not newer than the last one: refused as stale;
    - every accepted target is clamped to the joint limits and to `max_step` per joint from
      the current target; `clamped` says whether that changed it.
    """

    def __init__(self, lower, upper, max_step: float, max_age_s: float, watchdog_s: float,
                 clock_ns: Callable[[], int]):
        self.lower = np.asarray(lower, float)
        self.upper = np.asarray(upper, float)
        self.max_step = max_step
        self.max_age_ns = int(max_age_s * 1e9)
        self.watchdog_ns = int(watchdog_s * 1e9)
        self.clock_ns = clock_ns
        self.last_seq = -1
        self.last_accept_ns: int | None = None  # None: never moved (no motion before a valid command)
        self.rejected = 0

    @property
    def dof(self) -> int:
        return len(self.lower)

    def admit(self, q, seq: int, stamp_ns: int, current_target: np.ndarray) -> Gated:
        try:
            arr = np.asarray(q, dtype=float)
            if arr.shape != (self.dof,):
                raise CommandRejected(f"command {seq} has {arr.size} joint values, this robot has {self.dof}")
            if not np.all(np.isfinite(arr)):
                raise CommandRejected(f"command {seq} holds NaN or inf: {arr.tolist()}")
            now = self.clock_ns()
            if stamp_ns and now - stamp_ns > self.max_age_ns:
                raise CommandRejected(f"command {seq} is stale: stamped {(now - stamp_ns) / 1e9:.2f} s ago "
                                      f"(limit {self.max_age_ns / 1e9:.2f} s)")
            if seq <= self.last_seq:
                raise CommandRejected(f"command {seq} is not newer than the last applied ({self.last_seq})")
        except CommandRejected:
            self.rejected += 1
            raise
        stepped = current_target + np.clip(arr - current_target, -self.max_step, self.max_step)
        target = np.clip(stepped, self.lower, self.upper)
        self.last_seq = seq
        self.last_accept_ns = now
        return Gated(target=target, clamped=not np.allclose(target, arr, atol=1e-12))

    def stale(self) -> bool:
        """Watchdog: commands stopped coming (hold position if still moving)."""
        return self.last_accept_ns is not None and self.clock_ns() - self.last_accept_ns > self.watchdog_ns
