"""A bounded queue shared fairly by its clients: a queryable's waiting line.

Each client (the querying session, see `client_of`) has a line of its own, at most `per_client`
long; workers take from the lines in turn (round robin), so a client that sends many queries waits
behind its own queries, not others behind it. When the whole queue is full, a client with fewer
places than the longest line still gets in: the newest entry of the longest line makes way, and
the caller refuses it (busy). A flood from some clients therefore neither fills another's place
nor delays it by more than one query per other client.
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Any, Generic, TypeVar

T = TypeVar("T")
ANONYMOUS = "anonymous"  # queries that name no source share one line


class Full(Exception):
    """No place for this client now: refuse the entry (busy)."""


def client_of(query: Any) -> str:
    """The querying session's id as the query carries it (zenoh source info), else ANONYMOUS.

    The source info is set by the sender: it tells well-behaved clients apart (every Bus query
    carries its session's id), it does not authenticate anyone. A peer that claims many ids gets a
    line per id, all of them inside the queue's one bound."""
    try:
        info = query.source_info
        return str(info.source_id.zid) if info is not None else ANONYMOUS
    except Exception:  # a query without the attribute (an older zenoh, a test double)
        return ANONYMOUS


class FairQueue(Generic[T]):
    """Thread-safe. `put(client, item)` never blocks: it returns the entry that made way (or None)
    or raises Full; `get()` blocks until an entry is there, returns None once closed."""

    def __init__(self, maxsize: int, per_client: int | None = None):
        if maxsize < 1:
            raise ValueError(f"queue size {maxsize} is out of range: use at least 1")
        self.maxsize = maxsize
        self.per_client = max(1, min(per_client or maxsize, maxsize))
        self._lines: dict[str, deque[T]] = {}
        self._turns: deque[str] = deque()  # clients with entries, in the order they are served
        self._size = 0
        self._closed = False
        self._cond = threading.Condition()

    def qsize(self) -> int:
        with self._cond:
            return self._size

    def clients(self) -> int:
        with self._cond:
            return len(self._lines)

    def put(self, client: str, item: T) -> T | None:
        with self._cond:
            if self._closed:
                raise Full("the queue is closed")
            line = self._lines.get(client)
            mine = len(line) if line is not None else 0
            if mine >= self.per_client:
                raise Full(f"{mine} queries of this client already waiting")
            evicted = None
            if self._size >= self.maxsize:
                longest = max(self._lines, key=lambda c: len(self._lines[c]))
                if len(self._lines[longest]) <= mine:
                    raise Full(f"{self._size} queries already waiting")
                evicted = self._lines[longest].pop()  # its newest: the oldest keep their turn
                self._size -= 1
                if not self._lines[longest]:
                    del self._lines[longest]
                    self._turns.remove(longest)
            if line is None:
                line = self._lines[client] = deque()
                self._turns.append(client)
            line.append(item)
            self._size += 1
            self._cond.notify()
            return evicted

    def get(self) -> T | None:
        with self._cond:
            while not self._size and not self._closed:
                self._cond.wait()
            if self._closed:
                return None
            client = self._turns.popleft()
            line = self._lines[client]
            item = line.popleft()
            self._size -= 1
            if line:
                self._turns.append(client)
            else:
                del self._lines[client]
            return item

    def close(self) -> list[T]:
        """Wake every worker (get() returns None) and return the entries never served."""
        with self._cond:
            self._closed = True
            left = [item for line in self._lines.values() for item in line]
            self._lines.clear()
            self._turns.clear()
            self._size = 0
            self._cond.notify_all()
            return left
