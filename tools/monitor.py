"""`eyehand monitor 'eyehand/**'`: a live table of what flows on the bus, refreshed in place."""

from __future__ import annotations

import argparse
import collections
import sys
import threading
import time
from dataclasses import dataclass, field

from schemas import MESSAGE_TYPES, Health, SchemaError, decode, decode_any
from schemas import keys as K
from services.bus import Bus, add_bus_arguments, bus_settings_from_args

RATE_WINDOW_S = 2.0


@dataclass
class KeyStats:
    type_name: str = "?"
    last_seq: int | None = None
    last_t: float = 0.0
    size: int = 0
    count: int = 0
    rejected: int = 0
    last_reason: str = ""
    arrivals: collections.deque = field(default_factory=lambda: collections.deque(maxlen=2000))


class MonitorTable:
    """Pure bookkeeping of what the monitor has seen; the clock is passed in."""

    def __init__(self) -> None:
        self.stats: dict[str, KeyStats] = {}
        self.health: dict[str, Health] = {}  # key -> the last health message of that service
        self.alive: dict[str, bool] = {}
        self._lock = threading.Lock()

    def observe(self, key: str, payload: bytes, t: float) -> None:
        with self._lock:
            st = self.stats.setdefault(key, KeyStats())
            st.count += 1
            st.size = len(payload)
            st.last_t = t
            st.arrivals.append(t)
            known = K.message_type_for(key)  # a key's type comes from the key table, not from the payload's _t
            try:
                msg = decode(payload, MESSAGE_TYPES[known], key=key) if known else decode_any(payload, key=key)
            except SchemaError as exc:
                st.rejected += 1
                st.last_reason = exc.reason
                return
            st.type_name = type(msg).__name__
            st.last_seq = msg.seq
            if isinstance(msg, Health):
                self.health[key] = msg

    def set_alive(self, key: str, alive: bool) -> None:
        with self._lock:
            self.alive[key] = alive

    def rows(self, now: float) -> list[tuple]:
        with self._lock:
            out = []
            for key in sorted(self.stats):
                st = self.stats[key]
                recent = [a for a in st.arrivals if now - a <= RATE_WINDOW_S]
                rate = len(recent) / RATE_WINDOW_S
                out.append((key, st.type_name, rate, st.last_seq, now - st.last_t, st.size, st.rejected))
            return out

    def render(self, now: float) -> str:
        header = f"{'key':<48} {'type':<16} {'rate Hz':>8} {'seq':>8} {'age s':>7} {'size':>9} {'rejected':>8}"
        lines = [header, "-" * len(header)]
        for key, type_name, rate, seq, age, size, rej in self.rows(now):
            seq_s = "-" if seq is None else str(seq)
            lines.append(f"{key:<48} {type_name:<16} {rate:>8.1f} {seq_s:>8} {age:>7.1f} {_size(size):>9} {rej:>8}")
        with self._lock:
            alive = sorted(k for k, v in self.alive.items() if v)
        lines += self._health_lines()
        lines.append("")
        lines.append("alive: " + (", ".join(k.split("/alive/", 1)[-1] + f" [{K.split_rig(k)}]" for k in alive) or "(none)"))
        return "\n".join(lines)


    def _health_lines(self) -> list[str]:
        """Each service's own counts: what reached it per key, and what it refused, per reason."""
        with self._lock:
            health = sorted(self.health.items())
        if not health:
            return []
        lines = ["", "health: received / rejected by reason, per key the service reads"]
        for key, h in health:
            queues = " ".join(f"{n}={d}" for n, d in sorted(h.queues.items()))
            lines.append(f"{h.service}.{h.ident} [{K.split_rig(key)}]" + (f"  queues {queues}" if queues else ""))
            reasons: dict[str, list[str]] = collections.defaultdict(list)
            for c in h.rejected:
                reasons[c.key].append(f"{c.reason}={c.count}")
            for k in sorted(set(h.received) | set(reasons)):
                lines.append(f"  {k:<46} received {h.received.get(k, 0):>7}  rejected {' '.join(reasons[k]) or '0'}")
            if h.last_error:
                lines.append(f"  last error: {h.last_error[:200]}")
        return lines


def _size(n: int) -> str:
    for unit in ("B", "kB", "MB"):
        if n < 1024 or unit == "MB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("key_expr", nargs="?", default="eyehand/**", help="Zenoh key expression (default: %(default)s)")
    parser.add_argument("--interval", type=float, default=0.5, help="refresh period in seconds")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds and print the table once (scripts, tests)")
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    table = MonitorTable()
    clock = time.monotonic
    with Bus(bus_settings_from_args(args), service="monitor") as bus:
        bus.subscribe_raw(args.key_expr, lambda key, payload: table.observe(key, payload, clock()))
        bus.watch_alive("eyehand/*/alive/**", table.set_alive)
        print(f"eyehand monitor: watching {args.key_expr}", file=sys.stderr, flush=True)
        start = clock()
        interactive = args.duration is None and sys.stdout.isatty()
        try:
            while args.duration is None or clock() - start < args.duration:
                time.sleep(args.interval)
                if interactive:
                    sys.stdout.write("\x1b[H\x1b[2J" + f"eyehand monitor  {args.key_expr}\n\n" + table.render(clock()) + "\n")
                    sys.stdout.flush()
                elif args.duration is None:
                    print(table.render(clock()), flush=True)
        except KeyboardInterrupt:
            pass
        if not interactive:
            print(table.render(clock()), flush=True)
    return 0
