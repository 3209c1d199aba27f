"""Frames in shared memory between two real OS processes on loopback, and the bytes path without it."""

import argparse
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from schemas import Frame
from services.bus import Bus, BusSettings, add_bus_arguments, bus_settings_from_args
from services.bus.session import zenoh_config
from tests.procs import wait_for

PEER = Path(__file__).with_name("frame_peer.py")
COUNT = 10  # frame_peer's frames: frame i is 480 x 640 x 3 pixels, each i

KEY = "eyehand/t/camera/main/frame"


def receive(port: int, *, peer_shm: bool, our_shm: bool, pool_bytes: int = 32 << 20) -> tuple[dict | None, list[bool]]:
    """Frames from the peer process, checked pixel by pixel: its counters, and whether each arrived in shared memory."""
    frames: list[Frame] = []
    in_shm: list[bool] = []
    done = threading.Event()
    with Bus(BusSettings.loopback(port, rig="t", shm=our_shm), service="test") as bus:
        bus.subscribe(KEY, Frame, lambda f, _k: (frames.append(f), len(frames) == COUNT and done.set()))
        bus.session.declare_subscriber(KEY, lambda s: in_shm.append(s.payload.as_shm() is not None))
        peer = subprocess.Popen([sys.executable, str(PEER), str(port), "on" if peer_shm else "off", str(pool_bytes)],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert peer.stdout.readline().strip() == "ready"
            peer.stdin.write("go\n")
            peer.stdin.flush()
            counts = json.loads(peer.stdout.readline())
            assert done.wait(10), f"{len(frames)} of {COUNT} frames arrived"
        finally:
            peer.kill()
            peer.wait(10)
    for i, f in enumerate(frames):
        assert f.image().shape == (480, 640, 3) and np.all(f.image() == i), f"frame {i} arrived changed"
    return counts, in_shm


def test_frames_travel_in_shared_memory_between_processes(free_port):
    counts, in_shm = receive(free_port, peer_shm=True, our_shm=True)
    assert counts == {"frames": COUNT, "fallbacks": 0}
    assert in_shm == [True] * COUNT


def test_a_peer_without_shared_memory_gets_the_same_frames_as_bytes(free_port):
    """Like a subscriber on another host: the publisher writes into shared memory, zenoh sends bytes."""
    counts, in_shm = receive(free_port, peer_shm=True, our_shm=False)
    assert counts == {"frames": COUNT, "fallbacks": 0}
    assert in_shm == [False] * COUNT


def test_with_shared_memory_off_frames_go_as_bytes(free_port):
    counts, in_shm = receive(free_port, peer_shm=False, our_shm=True)
    assert counts is None  # no pool at all
    assert in_shm == [False] * COUNT


def test_a_full_pool_sends_bytes_instead(free_port):
    counts, _in_shm = receive(free_port, peer_shm=True, our_shm=True, pool_bytes=4096)
    assert counts == {"frames": 0, "fallbacks": COUNT}


@pytest.mark.parametrize("argv, shm", [([], True), (["--no-shm"], False), (["--port", "7000", "--no-shm"], False)])
def test_no_shm_flag_reaches_the_settings_the_children_and_zenoh(argv, shm):
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    settings = bus_settings_from_args(parser.parse_args(argv))
    assert settings.shm is shm
    assert bus_settings_from_args(parser.parse_args(settings.cli_args())).shm is shm
    assert json.loads(zenoh_config(settings).get_json("transport/shared_memory"))["enabled"] is shm


def test_a_pool_held_by_a_stuck_subscriber_waits_once_then_sends_bytes(free_port):
    """Buffers come back when the subscribers let them go; one still held blocks no camera beyond WAIT_S."""
    from services.bus.shm import WAIT_S

    held: list = []  # a subscriber that keeps every sample: its buffers never come back
    img = np.zeros((480, 640, 3), np.uint8)  # 0.9 MB: two fit the pool
    with Bus(BusSettings.loopback(free_port, rig="t"), service="test", shm_pool_bytes=2 << 20) as bus:
        bus.session.declare_subscriber(KEY, lambda s: held.append(s.payload))
        pub = bus.publisher(KEY)
        pub.put_frame("main", img)
        pub.put_frame("main", img)
        assert (bus.shm.frames, bus.shm.fallbacks) == (2, 0)
        t0 = time.monotonic()
        pub.put_frame("main", img)  # no room: waits for a buffer, in vain
        assert time.monotonic() - t0 >= WAIT_S
        pub.put_frame("main", img)  # still none: bytes at once
        assert (bus.shm.frames, bus.shm.fallbacks) == (2, 2)
        # Delivery runs on zenoh's threads: on loaded cores a sample can land after put returns.
        assert wait_for(lambda: len(held) == 4)
        held.clear()  # the subscriber lets go
        pub.put_frame("main", img)
        assert (bus.shm.frames, bus.shm.fallbacks) == (3, 2)
        assert wait_for(lambda: len(held) == 1)
        assert held[0].as_shm() is not None
