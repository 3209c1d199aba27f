"""Restart decisions for supervised services: exponential backoff, a restart cap, a clear verdict.

Pure logic: no processes, no sleeping. The caller (``tools.up``) reports starts and exits and asks
which services are due; the clock is injected, so tests drive it with a fake one.

A service that exits is restarted after ``initial_backoff * factor**k`` seconds (k = restarts in a
row, capped at ``max_backoff``). A run that lasted ``healthy_after`` seconds or more counts as
healthy and resets k. More than ``max_restarts`` exits inside ``window`` seconds means the
service keeps dying: it is given up and the verdict says how often it died, how fast, and how.
"""

from __future__ import annotations

import enum
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class SupervisorError(RuntimeError):
    """The supervisor was asked about a service it does not know, or out of order."""


class RestartPolicy(BaseModel):
    """When and how fast a service that exited is started again."""

    model_config = ConfigDict(extra="forbid")

    restart: Literal["on-failure", "always", "never"] = Field(
        "on-failure", description="on-failure: restart unless it exited with code 0; always: restart on any exit"
    )
    initial_backoff: float = Field(0.5, gt=0, le=60, description="seconds before the first restart")
    factor: float = Field(2.0, ge=1, le=10, description="each restart in a row waits this much longer")
    max_backoff: float = Field(30.0, gt=0, le=600, description="the longest wait between restarts, seconds")
    max_restarts: int = Field(5, ge=0, le=1000, description="exits tolerated inside `window` before giving up")
    window: float = Field(60.0, gt=0, le=86400, description="seconds over which exits are counted")
    healthy_after: float = Field(10.0, gt=0, le=3600, description="a run this long resets the backoff")

    @model_validator(mode="after")
    def _ordered(self) -> RestartPolicy:
        if self.max_backoff < self.initial_backoff:
            raise ValueError(f"max_backoff {self.max_backoff} is below initial_backoff {self.initial_backoff}")
        return self

    def backoff(self, in_a_row: int) -> float:
        """Wait before restart number `in_a_row` (0-based) of an unbroken series of failures."""
        return min(self.max_backoff, self.initial_backoff * self.factor ** min(in_a_row, 64))


class State(enum.Enum):
    PENDING = "pending"  # not started yet, or waiting out its backoff
    RUNNING = "running"
    DONE = "done"  # exited and not to be restarted (code 0 under on-failure, or restart: never)
    FAILED = "failed"  # kept dying: given up
    STOPPED = "stopped"  # stopped by us (shutdown)


@dataclass
class Verdict:
    """What the supervisor decided about one exit."""

    name: str
    state: State
    restart_at: float | None
    message: str


@dataclass
class _Service:
    policy: RestartPolicy
    state: State = State.PENDING
    due: float | None = 0.0
    started_at: float | None = None
    in_a_row: int = 0
    starts: int = 0
    exits: deque = field(default_factory=deque)  # times of recent exits, within the window
    last_code: int | None = None


def describe_exit(code: int) -> str:
    """'exit code 2' or 'killed by signal 9 (SIGKILL)' (Popen reports signals as negative codes)."""
    if code >= 0:
        return f"exit code {code}"
    import signal

    try:
        name = signal.Signals(-code).name
    except ValueError:
        name = "?"
    return f"killed by signal {-code} ({name})"


class Supervisor:
    """Tracks every service's runs and says when to (re)start it; all times come from the caller."""

    def __init__(self, policies: dict[str, RestartPolicy], clock: Callable[[], float] = time.monotonic):
        self._clock = clock
        now = clock()
        self._services = {name: _Service(policy, due=now) for name, policy in policies.items()}

    def now(self) -> float:
        return self._clock()

    def _get(self, name: str) -> _Service:
        try:
            return self._services[name]
        except KeyError:
            raise SupervisorError(f"unknown service {name!r}; known: {', '.join(self._services)}") from None

    def state(self, name: str) -> State:
        return self._get(name).state

    def starts(self, name: str) -> int:
        return self._get(name).starts

    def last_code(self, name: str) -> int | None:
        """Exit code of its last run (None: never exited)."""
        return self._get(name).last_code

    def due(self) -> list[str]:
        """Services to start now, in the order they were given."""
        now = self._clock()
        return [n for n, s in self._services.items() if s.state is State.PENDING and s.due is not None and s.due <= now]

    def next_due(self) -> float | None:
        times = [s.due for s in self._services.values() if s.state is State.PENDING and s.due is not None]
        return min(times) if times else None

    def started(self, name: str) -> None:
        s, now = self._get(name), self._clock()
        if s.state is not State.PENDING:
            raise SupervisorError(f"{name} started while {s.state.value}")
        s.state, s.started_at, s.due = State.RUNNING, now, None
        s.starts += 1

    def exited(self, name: str, code: int) -> Verdict:
        """Record an exit and decide: restart later, done, or given up (with the reason)."""
        s, now = self._get(name), self._clock()
        if s.state is not State.RUNNING:
            raise SupervisorError(f"{name} exited while {s.state.value}")
        ran = now - (s.started_at if s.started_at is not None else now)
        s.last_code = code
        how = describe_exit(code)
        if s.policy.restart == "never" or (s.policy.restart == "on-failure" and code == 0):
            s.state = State.DONE
            return Verdict(name, State.DONE, None, f"{name} exited ({how}) after {ran:.1f} s; not restarting (restart: {s.policy.restart})")
        if ran >= s.policy.healthy_after:
            s.in_a_row = 0
        s.exits.append(now)
        while s.exits and s.exits[0] < now - s.policy.window:
            s.exits.popleft()
        if len(s.exits) > s.policy.max_restarts:
            s.state = State.FAILED
            return Verdict(
                name,
                State.FAILED,
                None,
                f"{name} keeps dying: it exited {len(s.exits)} times within {s.policy.window:.0f} s "
                f"(last: {how} after {ran:.1f} s); giving up after {s.starts} starts. "
                f"Check its log above, then restart the stack.",
            )
        delay = s.policy.backoff(s.in_a_row)
        s.in_a_row += 1
        s.state, s.due = State.PENDING, now + delay
        return Verdict(name, State.PENDING, s.due, f"{name} exited ({how}) after {ran:.1f} s; restarting in {delay:.1f} s")

    def stopped(self, name: str) -> None:
        """We stopped it on purpose (shutdown): never restart."""
        s = self._get(name)
        s.state, s.due = State.STOPPED, None

    def active(self) -> bool:
        """Anything still running or waiting to (re)start?"""
        return any(s.state in (State.PENDING, State.RUNNING) for s in self._services.values())

    def failed(self) -> list[str]:
        return [n for n, s in self._services.items() if s.state is State.FAILED]
