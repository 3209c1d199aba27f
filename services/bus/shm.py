"""Frames in shared memory: each process writes its outgoing frames into a pool of its own.

Zenoh negotiates shared memory per link: a subscriber on the same host (its session with shared
memory enabled) maps the publisher's buffer and reads it in place; a subscriber on another host, or
one with shared memory off, gets the same bytes over the network, serialised by zenoh. So a
publisher never needs to know where its subscribers are.

A full pool (subscribers still holding their buffers: frozen, slow) or a host without POSIX shared
memory never stops a frame: the publisher waits at most WAIT_S for a buffer to come free (the pace
of subscribers that are just behind), then sends plain bytes instead; after such a wait in vain (a
stuck subscriber) it no longer waits until a buffer comes free again.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

log = logging.getLogger("eyehand.bus")
POOL_BYTES = 32 * 1024 * 1024  # about 30 frames of 1 MB in flight at once
WAIT_S = 0.002  # at most this long for a buffer, a small part of a camera period
RETRY_S = 50e-6


class ShmPool:
    """One process's shared-memory pool for frames, created on the first frame; counts what went where."""

    def __init__(self, size: int = POOL_BYTES):
        self.size = size
        self.frames = 0  # frames written into shared memory
        self.fallbacks = 0  # frames sent as bytes: no pool, or no room in it
        self._provider: zenoh.shm.ShmProvider | None = None
        self._broken = False
        self._starved = False  # waited WAIT_S in vain: do not wait again until a buffer comes free
        self._lock = threading.Lock()
        self._policy = zenoh.shm.GarbageCollect()  # never zenoh's BlockOn: no wait without an end

    def _get_provider(self) -> zenoh.shm.ShmProvider | None:
        with self._lock:
            if self._provider is None and not self._broken:
                try:
                    self._provider = zenoh.shm.ShmProvider.default_backend(self.size)
                except Exception as exc:  # no /dev/shm, a limit on it, a zenoh built without shared memory
                    self._broken = True
                    log.warning("no shared memory for frames (%s): they go as bytes", exc)
            return self._provider

    def _alloc(self, provider: zenoh.shm.ShmProvider, size: int) -> zenoh.shm.ZShmMut | None:
        try:
            # Collect first, so the buffer just let go is taken again while it is still in cache: a
            # pool gone round before it collects hands out cold memory, slower to write and to read.
            provider.garbage_collect()
            return provider.alloc(size, self._policy)
        except zenoh.ZError:  # out of memory: every buffer still held by some subscriber
            return None

    def put(self, zpub: zenoh.Publisher, payload: bytes) -> bool:
        """Publish `payload` from a shared-memory buffer; False (nothing sent) when there is none."""
        provider = self._get_provider()
        buf = None
        if provider is not None and len(payload) <= self.size:
            buf = self._alloc(provider, len(payload))
            if buf is None and not self._starved:
                deadline = time.monotonic() + WAIT_S
                while buf is None and time.monotonic() < deadline:
                    time.sleep(RETRY_S)
                    buf = self._alloc(provider, len(payload))
            self._starved = buf is None
        with self._lock:
            if buf is None:
                self.fallbacks += 1
            else:
                self.frames += 1
        if buf is None:
            return False
        buf[:] = payload
        zpub.put(buf)
        return True

    def close(self) -> None:
        with self._lock:
            self._provider = None  # buffers still in flight keep their segment alive
            self._broken = True
