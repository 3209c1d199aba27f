"""`eyehand up STACK [--host H]`: start the services a stack file assigns to this host and supervise them.

A stack (deploy/stacks/*.yaml) lists services: a name, a host label, the `eyehand run` arguments
(or a raw command), optional environment. `up` starts the ones for --host as child processes,
prefixes and streams their output (`[robot-sim] ...`), restarts crashed ones with exponential
backoff up to a cap (tools.supervisor), says clearly when one keeps dying, and on Ctrl-C/SIGTERM
stops them all: the stop signal, then SIGKILL after a grace period.
"""

from __future__ import annotations

import argparse
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import IO

from services.runtime import stop_on_signals
from tools.stack import Planned, StackError, display, load_stack, parse_sets, plan, stack_path
from tools.supervisor import State, Supervisor

# -- running ---------------------------------------------------------------------------------------


@dataclass
class _Child:
    spec: Planned
    proc: subprocess.Popen | None = None
    reader: threading.Thread | None = None
    tail: deque = field(default_factory=lambda: deque(maxlen=8))


class LogMux:
    """Writes every child's lines with a `[name]` prefix, one whole line at a time."""

    COLOURS = (36, 33, 35, 32, 34, 91, 96, 93)

    def __init__(self, names: list[str], out: IO[str], colour: bool):
        self._width = max([len(n) for n in names] + [2])
        self._out = out
        self._lock = threading.Lock()
        self._colour = {n: self.COLOURS[i % len(self.COLOURS)] for i, n in enumerate(names)} if colour else {}

    def line(self, name: str, text: str) -> None:
        prefix = f"[{name}]".ljust(self._width + 2)
        if name in self._colour:
            prefix = f"\x1b[{self._colour[name]}m{prefix}\x1b[0m"
        with self._lock:
            self._out.write(f"{prefix} {text}\n")
            self._out.flush()

    def say(self, text: str) -> None:
        self.line("up", text)


class StackRunner:
    """Starts, watches, restarts and stops the planned children. `run(stop)` returns the exit code."""

    def __init__(self, planned: list[Planned], *, stop_signal: str = "SIGTERM", stop_grace: float = 5.0,
                 out: IO[str] | None = None, clock: Callable[[], float] = time.monotonic, poll: float = 0.05,
                 exit_with: str | None = None):
        self.children = {p.name: _Child(p) for p in planned}
        if exit_with is not None and exit_with not in self.children:
            raise StackError(f"--exit-with {exit_with!r} is not started here; services: {', '.join(self.children)}")
        self.exit_with = exit_with
        self.hurry = threading.Event()  # a second Ctrl-C: skip the grace period
        self.supervisor = Supervisor({p.name: p.policy for p in planned}, clock=clock)
        self.stop_signal = getattr(signal, stop_signal)
        self.stop_grace = stop_grace
        out = out or sys.stdout
        self.log = LogMux([*self.children, "up"], out, colour=out.isatty() and not os.environ.get("NO_COLOR"))
        self.poll = poll

    def _pump(self, child: _Child) -> None:
        assert child.proc is not None and child.proc.stdout is not None
        for raw in child.proc.stdout:
            text = raw.decode(errors="replace").rstrip("\r\n")
            child.tail.append(text)
            self.log.line(child.spec.name, text)

    def _start(self, child: _Child) -> None:
        spec = child.spec
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **spec.env}
        self.supervisor.started(spec.name)
        n = self.supervisor.starts(spec.name)
        self.log.say(f"starting {spec.name}{f' (start {n})' if n > 1 else ''}: {display(spec.argv)}")
        try:
            # Own session: a Ctrl-C in the terminal reaches `up` only, which then stops children in order.
            child.proc = subprocess.Popen(spec.argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                          stderr=subprocess.STDOUT, env=env, start_new_session=True)
        except OSError as exc:
            child.proc = None
            self.log.say(f"{spec.name}: cannot execute {spec.argv[0]!r}: {exc.strerror or exc}")
            self._exited(child, 127)
            return
        child.tail.clear()
        child.reader = threading.Thread(target=self._pump, args=(child,), name=f"log-{spec.name}", daemon=True)
        child.reader.start()

    def _exited(self, child: _Child, code: int) -> None:
        if child.reader is not None:
            child.reader.join(timeout=1.0)  # print its last words before the verdict
        verdict = self.supervisor.exited(child.spec.name, code)
        self.log.say(verdict.message)
        if verdict.state is State.FAILED and child.tail:
            self.log.say(f"last output of {child.spec.name}:")
            for text in list(child.tail)[-3:]:
                self.log.say(f"  | {text}")
        child.proc = None

    def _signal_all(self, sig: int, children: list[_Child]) -> None:
        for child in children:
            try:
                os.killpg(child.proc.pid, sig)  # the whole group: a service's own helpers go too
            except ProcessLookupError:
                pass

    def shutdown(self) -> None:
        """Stop signal to every running child, newest service first; SIGKILL whoever outlives the grace."""
        running = [c for c in reversed(self.children.values()) if c.proc is not None and c.proc.poll() is None]
        for c in self.children.values():
            if self.supervisor.state(c.spec.name) in (State.PENDING, State.RUNNING):
                self.supervisor.stopped(c.spec.name)
        if not running:
            return
        self.log.say(f"stopping {', '.join(c.spec.name for c in running)} ({signal.Signals(self.stop_signal).name}, "
                     f"SIGKILL after {self.stop_grace:.0f} s)")
        self._signal_all(self.stop_signal, running)
        deadline = time.monotonic() + self.stop_grace
        while time.monotonic() < deadline and not self.hurry.is_set() and any(c.proc.poll() is None for c in running):
            time.sleep(0.05)
        stubborn = [c for c in running if c.proc.poll() is None]
        if stubborn:
            why = "asked twice" if self.hurry.is_set() else f"still running after {self.stop_grace:.0f} s"
            self.log.say(f"killing {', '.join(c.spec.name for c in stubborn)}: {why}")
            self._signal_all(signal.SIGKILL, stubborn)
        for c in running:
            code = c.proc.wait()
            if c.reader is not None:
                c.reader.join(timeout=1.0)
            self.log.say(f"{c.spec.name} stopped ({'ok' if code in (0, -self.stop_signal) else f'exit code {code}'})")

    def run(self, stop: threading.Event) -> int:
        try:
            while not stop.is_set():
                for name in self.supervisor.due():
                    self._start(self.children[name])
                for child in self.children.values():
                    if child.proc is not None and (code := child.proc.poll()) is not None:
                        self._exited(child, code)
                if not self.supervisor.active():
                    break
                if self.exit_with and self.supervisor.state(self.exit_with) in (State.DONE, State.FAILED):
                    break
                stop.wait(self.poll)
        finally:
            self.shutdown()
        if self.exit_with and self.supervisor.state(self.exit_with) in (State.DONE, State.FAILED):
            code = self.supervisor.last_code(self.exit_with)
            self.log.say(f"{self.exit_with} finished: the stack exits with its code {code}")
            return 1 if code is None else (code if code >= 0 else 128 - code)
        failed = self.supervisor.failed()
        if failed:
            self.log.say(f"gave up on {', '.join(failed)}")
            return 1
        return 0


# -- command ---------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[0]
    parser.epilog = ("examples: eyehand up local | eyehand up deploy/stacks/split.yaml --host arm --set router=10.0.0.5 "
                     "| eyehand up split --host all (the whole split stack on one machine) | eyehand up split --host all --list")
    parser.add_argument("stack", help="a stack file (deploy/stacks/NAME.yaml) or a bare NAME from deploy/stacks")
    parser.add_argument("--host", default=None,
                        help="start the services of this host label; 'all' starts every service here "
                             "(default: the stack's only host)")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="override a stack variable, e.g. --set router=10.0.0.5 (repeatable)")
    parser.add_argument("--exit-with", default=None, metavar="SERVICE",
                        help="when SERVICE finishes (or is given up), stop the rest and exit with its exit code "
                             "(e.g. a controller started with --once)")
    parser.add_argument("--list", action="store_true", help="print what would start on this host and exit")


def run(args: argparse.Namespace) -> int:
    try:
        stack = load_stack(stack_path(args.stack))
        planned = plan(stack, args.host, parse_sets(args.set))
    except StackError as exc:
        print(f"eyehand up: {exc}", file=sys.stderr)
        return 2
    if args.list:
        for p in planned:
            env = " ".join(f"{k}={shlex.quote(v)}" for k, v in p.env.items())
            print(f"{p.host:>8}  {p.name:<12} {env + ' ' if env else ''}{display(p.argv)}")
        return 0
    if not planned:
        print(f"eyehand up: nothing to start for host {args.host!r}", file=sys.stderr)
        return 2
    try:
        runner = StackRunner(planned, stop_signal=stack.stop_signal, stop_grace=stack.stop_grace, exit_with=args.exit_with)
    except StackError as exc:
        print(f"eyehand up: {exc}", file=sys.stderr)
        return 2
    stop = stop_on_signals(on_again=runner.hurry.set)  # a second signal: stop at once
    runner.log.say(f"stack {stack.name}: {len(planned)} service(s) on host {args.host or planned[0].host}; Ctrl-C stops them (twice: at once)")
    return runner.run(stop)


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="eyehand up")
    add_arguments(_p)
    raise SystemExit(run(_p.parse_args()))
