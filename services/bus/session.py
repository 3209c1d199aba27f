"""Typed access to the Zenoh bus: publish, subscribe, query and liveliness, with clean close.

Callbacks run on Zenoh's threads. Nothing raises out of them: a payload that fails to decode is
counted per key, logged with the key and the reason (at most once a second per key) and dropped;
an exception in user code is logged the same way.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any, TypeVar

import zenoh

from schemas import Health, Message, SchemaError, decode, encode, encode_frame
from schemas.codec import now_ns
from schemas.messages import KeyCount
from services.bus.config import BusSettings
from services.bus.errors import QueryRefused, QueryTimeout, RemoteError
from services.bus.fair import FairQueue, Full, client_of
from services.bus.shm import POOL_BYTES, ShmPool

log = logging.getLogger("eyehand.bus")
HEALTH_PERIOD_S = 1.0
SLOW = "slow"  # a queryable's triage sends a request that will wait to its slow lane
M = TypeVar("M", bound=Message)


def zenoh_config(settings: BusSettings) -> zenoh.Config:
    conf = zenoh.Config.from_file(str(settings.profile_path()))
    if settings.mode:
        conf.insert_json5("mode", json.dumps(settings.mode))
    if settings.connect:
        conf.insert_json5("connect/endpoints", json.dumps(settings.connect))
    if settings.listen:
        conf.insert_json5("listen/endpoints", json.dumps(settings.listen))
    # Off, no link of this session uses shared memory: what it sends and what it gets goes as bytes.
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(settings.shm))
    return conf


class RejectLog:
    """Counts received and rejected messages per key (rejected also per reason), and logs the
    rejections without flooding."""

    def __init__(self, clock: Callable[[], float] = time.monotonic):
        self.received: dict[str, int] = defaultdict(int)
        self.counts: dict[str, int] = defaultdict(int)
        self.by_reason: dict[tuple[str, str], int] = defaultdict(int)
        self.last_error = ""
        self._last_log: dict[str, float] = {}
        self._clock = clock
        self._lock = threading.Lock()

    def reject(self, key: str, message: str, reason: str = "schema") -> None:
        """`message` says what was wrong; `reason` is its short name, counted (schema, stale, busy, ...)."""
        with self._lock:
            self.counts[key] += 1
            self.by_reason[key, reason] += 1
            self.last_error = f"{key}: {message}"
            n = self.counts[key]
            now = self._clock()
            if now - self._last_log.get(key, -1e9) < 1.0:
                return
            self._last_log[key] = now
        log.warning("rejected message on %s (%d so far): %s", key, n, message)

    def receive(self, key: str) -> None:
        with self._lock:
            self.received[key] += 1

    def total(self) -> int:
        return sum(self.counts.values())

    def health(self, service: str, ident: str, queues: dict[str, int]) -> Health:
        with self._lock:
            return Health(service=service, ident=ident, received=dict(list(self.received.items())[:256]),
                          rejected=[KeyCount(key=k, reason=r, count=n) for (k, r), n in list(self.by_reason.items())[:256]],
                          queues=queues, last_error=self.last_error[:2000])


def _raise(exc: Exception):
    raise exc


class Publisher:
    """Publishes messages on one key, numbering them (seq) and stamping them. Frames go from
    shared memory when the bus has a pool (services/bus/shm.py), else as bytes."""

    def __init__(self, zpub: zenoh.Publisher, key: str, shm: ShmPool | None = None,
                 seal: Callable[[Message], None] | None = None):
        self._pub = zpub
        self._shm = shm
        self._seal = seal  # last touch before encoding, after seq and stamp (a command's signature)
        self.key = key
        self.seq = 0
        self._lock = threading.Lock()

    def _next(self) -> int:
        with self._lock:
            self.seq += 1
            return self.seq

    def put(self, msg: Message) -> Message:
        msg.seq = self._next()
        msg.stamp_ns = now_ns()
        self._send(msg)
        return msg

    def _send(self, msg: Message) -> None:
        if self._seal is not None:
            self._seal(msg)
        self._pub.put(encode(msg))

    def put_frame(self, camera: str, image, *, world_seq: int = -1, capture_ns: int = 0,
                  carrier_hidden: bool = False, scene_hidden: bool = False) -> int:
        seq = self._next()
        payload = encode_frame(camera, image, seq=seq, world_seq=world_seq, capture_ns=capture_ns,
                               carrier_hidden=carrier_hidden, scene_hidden=scene_hidden)
        if self._shm is None or not self._shm.put(self._pub, payload):
            self._pub.put(payload)
        return seq

    def repeat(self, msg: Message) -> Message:
        """Send `msg` again under its seq with a fresh stamp (a command's repeat: see JointCommand)."""
        msg.stamp_ns = now_ns()
        self._send(msg)
        return msg

    def put_bytes(self, payload: bytes) -> None:
        self._pub.put(payload)


class Bus:
    """One Zenoh session of one process, with typed helpers. Use as a context manager."""

    def __init__(self, settings: BusSettings | None = None, *, service: str = "tool", shm_pool_bytes: int = POOL_BYTES):
        self.settings = settings or BusSettings()
        # This process's frames in shared memory (settings.shm); `shm.frames` and `shm.fallbacks` count them.
        self.shm = ShmPool(shm_pool_bytes) if self.settings.shm else None
        self.rig = self.settings.rig
        self.service = service
        self.rejects = RejectLog()
        self._decls: list[Any] = []
        self._tokens: list[Any] = []
        self._pools: list[FairQueue] = []
        self._source: zenoh.EntityGlobalId | None = None  # this session's id on its queries (see query)
        self._source_sn = 0
        self._source_lock = threading.Lock()
        self._queues: dict[str, Callable[[], int]] = {}  # name -> its depth now (health)
        self._closing = threading.Event()
        self._closed = False
        self.session = zenoh.open(zenoh_config(self.settings))

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything and close the session (an open session can abort the process at exit)."""
        if self._closed:
            return
        self._closed = True
        self._closing.set()
        for decl in reversed(self._tokens + self._decls):
            try:
                decl.undeclare()
            except Exception as exc:  # already gone with a dying session: nothing left to undo
                log.debug("undeclare failed: %s", exc)
        for pending in self._pools:  # the workers stop; the queries still waiting end with no reply
            for query, _request in pending.close():
                try:
                    query.drop()
                except Exception as exc:  # the session is going anyway
                    log.debug("query not ended at close: %s", exc)
        self.session.close()
        if self.shm is not None:
            self.shm.close()

    # -- publish / subscribe -------------------------------------------------------------
    def publisher(self, key: str, *, express: bool = False, seal: Callable[[Message], None] | None = None) -> Publisher:
        # Drop, never block, on congestion (zenoh's default for puts, named here because it is a safety
        # property): a subscriber that reads slowly or not at all loses its own messages, while the
        # publisher and every other subscriber go on (docs/safety.md, the slow-subscriber chaos test).
        zpub = self.session.declare_publisher(key, express=express, congestion_control=zenoh.CongestionControl.DROP)
        self._decls.append(zpub)
        return Publisher(zpub, key, self.shm, seal)

    def subscribe(self, key_expr: str, cls: type[M], callback: Callable[[M, str], None]) -> Any:
        """Call `callback(msg, key)` for every valid message; count and log the rest."""

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            if sample.kind != zenoh.SampleKind.PUT:
                return
            self.rejects.receive(key)
            try:
                msg = decode(sample.payload.to_bytes(), cls, key=key)
            except SchemaError as exc:
                self.rejects.reject(key, str(exc))
                return
            try:
                callback(msg, key)
            except Exception as exc:
                log.exception("handler for %s failed: %s", key, exc)

        sub = self.session.declare_subscriber(key_expr, on_sample)
        self._decls.append(sub)
        return sub

    def subscribe_raw(self, key_expr: str, callback: Callable[[str, bytes], None]) -> Any:
        """Undecoded payloads (monitor, record)."""

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            try:
                callback(str(sample.key_expr), sample.payload.to_bytes())
            except Exception as exc:
                log.exception("raw handler for %s failed: %s", sample.key_expr, exc)

        sub = self.session.declare_subscriber(key_expr, on_sample)
        self._decls.append(sub)
        return sub

    # -- query / queryable ---------------------------------------------------------------
    def queryable(self, key: str, request_cls: type[Message] | None, handler: Callable[[Any], Message], *,
                  workers: int = 0, backlog: int = 64, triage: Callable[[Any], Message | str | None] | None = None,
                  slow_workers: int = 1, slow_backlog: int = 16, per_client: float = 0.25) -> Any:
        """Answer queries on `key` with `handler(request) -> Message`; errors become error replies.

        `workers=0` answers on Zenoh's thread: only for handlers that return at once. A handler that
        may wait or compute gets `workers` threads of its own and a queue of `backlog` queries; a
        query beyond that is refused at once (busy), so slow or hostile clients never stall Zenoh's
        threads (the other subscriptions of this process) nor wait in an unbounded line. The queue is
        shared fairly by the querying sessions (services/bus/fair.py): each holds at most
        `per_client` of its places, the workers serve the sessions in turn, and a session with
        fewer places waiting than another still gets in when the queue is full, so a flood from
        some clients neither fills another's place nor delays its queries.
        `triage(request)` (on Zenoh's thread, quick) may answer a request at once (a Message: e.g.
        one that asks for nothing there is), or send it to the slow lane (SLOW: one that will wait),
        which has `slow_workers` threads and `slow_backlog` places of its own: requests that wait
        never take the place of the others."""
        def respond(query: zenoh.Query, produce: Callable[[], Message | None]) -> None:
            try:
                query.reply(key, encode(produce()))
            except SchemaError as exc:
                self.rejects.reject(key, str(exc))
                query.reply_err(str(exc).encode())
            except QueryRefused as exc:
                self.rejects.reject(key, str(exc), exc.reason)
                query.reply_err(str(exc).encode())
            except Exception as exc:
                log.exception("queryable %s failed", key)
                query.reply_err(f"{type(exc).__name__}: {exc}".encode())
            finally:
                query.drop()

        def request_of(query: zenoh.Query) -> Any:
            self.rejects.receive(key)
            if request_cls is None:
                return None
            if query.payload is None:
                raise SchemaError(f"query carries no {request_cls.__name__} payload", key=key)
            return decode(query.payload.to_bytes(), request_cls, key=key)

        if workers == 0:
            def on_query(query: zenoh.Query) -> None:
                respond(query, lambda: handler(request_of(query)))
        else:
            name = key.rsplit("/", 1)[-1]
            lanes = {None: self._query_lane(f"queries.{name}", workers, backlog, per_client, handler, respond)}
            if triage is not None:
                lanes[SLOW] = self._query_lane(f"queries.{name}.slow", slow_workers, slow_backlog, per_client,
                                               handler, respond)

            def on_query(query: zenoh.Query) -> None:
                try:
                    request = request_of(query)
                    quick = triage(request) if triage is not None else None
                except Exception as exc:  # bad request: respond() names it
                    respond(query, lambda exc=exc: _raise(exc))
                    return
                if isinstance(quick, Message):
                    respond(query, lambda: quick)
                    return
                pending = lanes[quick]
                try:
                    evicted = pending.put(client_of(query), (query, request))
                except Full as exc:
                    evicted = (query, request)
                    why = str(exc)
                else:
                    why = "another client's query took its place"
                if evicted is not None:
                    message = f"busy: {why} on {key}; ask again"
                    respond(evicted[0], lambda: _raise(QueryRefused(message, "busy")))
        # On Zenoh's own thread (not the default: one Python thread fed by one queue per queryable), so
        # that a query never waits behind hundreds a hostile client queued before it: every on_query
        # above returns at once (a quick handler, a triage, or a place in a lane).
        q = self.session.declare_queryable(key, zenoh.handlers.Callback(on_query, indirect=False))
        self._decls.append(q)
        return q

    def _query_lane(self, name: str, workers: int, backlog: int, per_client: float, handler: Callable[[Any], Message],
                    respond: Callable[[zenoh.Query, Callable[[], Message]], None]) -> FairQueue:
        pending: FairQueue[tuple[zenoh.Query, Any]] = FairQueue(backlog, max(1, int(backlog * per_client)))

        def work() -> None:
            while (item := pending.get()) is not None:
                respond(item[0], lambda item=item: handler(item[1]))

        for i in range(workers):
            threading.Thread(target=work, name=f"{name}-{i}", daemon=True).start()
        self._pools.append(pending)
        self._queues[name] = pending.qsize
        return pending

    def query(self, key: str, request: Message | None, reply_cls: type[M], *, timeout: float = 2.0) -> M:
        """Send one query and return the first reply, decoded; raise QueryTimeout or RemoteError."""
        payload = encode(request) if request is not None else None
        replies = self.session.get(key, payload=payload, timeout=timeout, source_info=self._next_source(key))
        for reply in replies:
            if reply.ok is not None:
                return decode(reply.ok.payload.to_bytes(), reply_cls, key=key)
            raise RemoteError(f"{key}: {reply.err.payload.to_bytes().decode(errors='replace')}")
        raise QueryTimeout(f"no reply on {key} within {timeout:.1f} s (is the service running?)")

    def _next_source(self, key: str) -> zenoh.SourceInfo:
        """This session's id, numbered per query: a queryable tells its clients apart by it (fair.py)."""
        with self._source_lock:
            if self._source is None:  # an entity id of this session: that of a querier on a key it asks
                querier = self.session.declare_querier(key)
                self._decls.append(querier)
                self._source = querier.id
            self._source_sn += 1
            return zenoh.SourceInfo(self._source, self._source_sn)

    # -- health --------------------------------------------------------------------------
    def add_queue(self, name: str, depth: Callable[[], int]) -> None:
        """Report this queue's depth in the health message."""
        self._queues[name] = depth

    def publish_health(self, ident: str, period_s: float = HEALTH_PERIOD_S) -> None:
        """Publish this process's Health on health/<service>.<ident> every `period_s` until close."""
        from schemas import keys

        pub = self.publisher(keys.service_health(self.rig, f"{self.service}.{ident}"))

        def loop() -> None:
            while not self._closing.wait(period_s):
                try:
                    pub.put(self.rejects.health(self.service, ident, {n: d() for n, d in list(self._queues.items())}))
                except Exception as exc:  # a session closing under us: the next round (if any) tells
                    log.warning("health not published: %s", exc)

        threading.Thread(target=loop, name="health", daemon=True).start()

    # -- liveliness ----------------------------------------------------------------------
    def declare_alive(self, ident: str) -> Any:
        """Announce this process as eyehand/<rig>/alive/<service>/<ident>; kept until close."""
        from schemas import keys

        token = self.session.liveliness().declare_token(keys.alive(self.rig, self.service, ident))
        self._tokens.append(token)
        return token

    def watch_alive(self, key_expr: str, on_change: Callable[[str, bool], None], *, history: bool = True) -> Any:
        """Call `on_change(key, alive)` when a liveliness token appears (True) or goes (False)."""

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                log.exception("liveliness handler for %s failed", sample.key_expr)

        sub = self.session.liveliness().declare_subscriber(key_expr, on_sample, history=history)
        self._decls.append(sub)
        return sub

    def alive_now(self, key_expr: str, timeout: float = 1.0) -> list[str]:
        return [str(r.ok.key_expr) for r in self.session.liveliness().get(key_expr, timeout=timeout) if r.ok is not None]
