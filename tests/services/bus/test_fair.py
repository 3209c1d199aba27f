"""The fair query queue: bounded per client, served in turn, a flood never takes another's place."""

import threading
import time

import pytest

from schemas import ServoGoal, encode
from services.bus import Bus, BusSettings
from services.bus.fair import ANONYMOUS, FairQueue, Full, client_of


def test_each_client_is_bounded_and_served_in_turn():
    q = FairQueue(8, per_client=3)
    for i in range(3):
        q.put("flood", f"f{i}")
    with pytest.raises(Full):
        q.put("flood", "f3")  # its share is full: refused at once
    q.put("servo", "s0")
    # the servo's query waits behind one of the flood's, not behind all of them
    assert [q.get() for _ in range(4)] == ["f0", "s0", "f1", "f2"]
    assert q.qsize() == 0 and q.clients() == 0


def test_a_full_queue_still_takes_a_client_with_fewer_places():
    q = FairQueue(4, per_client=4)
    for i in range(4):
        q.put("flood", i)
    assert q.put("servo", "s") == 3  # the flood's newest made way (the caller refuses it busy)
    assert q.qsize() == 4
    with pytest.raises(Full):
        q.put("flood", 9)  # a full queue and already the longest line
    assert q.get() == 0 and q.get() == "s"


def test_many_claimed_ids_still_leave_a_place_for_another():
    q = FairQueue(4)
    for i in range(4):
        q.put(f"sybil{i}", i)
    assert q.put("servo", "s") == 0  # a line of one made way
    assert q.clients() == 4 and q.qsize() == 4
    assert sorted(str(q.get()) for _ in range(4)) == ["1", "2", "3", "s"]


def test_close_wakes_the_workers_and_hands_back_what_waits():
    q = FairQueue(4)
    got = []
    worker = threading.Thread(target=lambda: got.append(q.get()))
    worker.start()
    q.put("a", 1)
    worker.join(5)
    assert got == [1]
    q.put("a", 2)
    q.put("b", 3)
    waiting = threading.Thread(target=lambda: got.append(q.get() if q.qsize() == 0 else "skip"))
    assert sorted(q.close()) == [2, 3]
    waiting.start()
    waiting.join(5)
    assert got == [1, None]
    with pytest.raises(Full):
        q.put("a", 4)


def test_client_of_names_the_source_session_or_anonymous():
    class Id:
        zid = "abc"

    class Info:
        source_id = Id()

    class Query:
        def __init__(self, info):
            self.source_info = info

    assert client_of(Query(Info())) == "abc"
    assert client_of(Query(None)) == ANONYMOUS
    assert client_of(object()) == ANONYMOUS


def test_a_flooding_session_cannot_take_the_place_of_another_on_a_real_queryable(free_port):
    settings = BusSettings.loopback(free_port, rig="t")
    release = threading.Event()

    def slow(goal: ServoGoal) -> ServoGoal:
        release.wait(0.05)  # a query worth some work
        return goal

    with Bus(settings, service="server") as server, Bus(settings) as hostile, Bus(settings) as client:
        server.queryable("eyehand/t/q", ServoGoal, slow, workers=1, backlog=8)
        time.sleep(0.5)
        # the flood names no source: one anonymous line of at most a quarter of the queue
        flood = [hostile.session.get("eyehand/t/q", payload=encode(ServoGoal(action="hold")), timeout=10) for _ in range(40)]
        t0 = time.perf_counter()
        reply = client.query("eyehand/t/q", ServoGoal(action="start", max_steps=7), ServoGoal, timeout=5)
        waited = time.perf_counter() - t0
        release.set()
        outcomes = [b"busy" in r.err.payload.to_bytes() if r.err is not None else False for rs in flood for r in rs]
    assert reply.max_steps == 7
    assert waited < 2.0, waited  # behind one flood query at a time, not forty
    assert sum(outcomes) >= 30, outcomes  # the excess was refused busy at once
