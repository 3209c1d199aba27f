"""Bus helpers across two real OS processes on a private loopback port (no mock of Zenoh)."""

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from schemas import ControllerStatus, JointCommand, ServoGoal
from services.bus import Bus, BusSettings, QueryTimeout, RemoteError

PEER = Path(__file__).with_name("peer_process.py")


@pytest.fixture
def peer(free_port):
    proc = subprocess.Popen([sys.executable, str(PEER), str(free_port), "t"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    yield proc
    if proc.poll() is None:
        proc.kill()
    proc.wait(10)


def wait_for(pred, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return False


def test_typed_messages_cross_processes_and_garbage_is_counted(peer, free_port):
    got: list[JointCommand] = []
    with Bus(BusSettings.loopback(free_port, rig="t"), service="test") as bus:
        bus.subscribe("eyehand/t/robot/*/command", JointCommand, lambda m, k: got.append(m))
        peer.stdin.write("go\n")  # the peer publishes once this subscription has reached it
        peer.stdin.flush()
        assert peer.stdout.readline().strip() == "sent"
        assert wait_for(lambda: len(got) == 20)
        assert [m.seq for m in got] == list(range(1, 21))
        assert got[3].q == pytest.approx([0.3, 0.0])
        assert wait_for(lambda: bus.rejects.counts["eyehand/t/robot/arm/command"] == 20)


def test_query_reply_and_remote_errors(peer, free_port):
    with Bus(BusSettings.loopback(free_port, rig="t"), service="test") as bus:
        assert wait_for(lambda: bus.alive_now("eyehand/t/alive/**", timeout=0.5))  # the peer's declarations are here
        status = bus.query("eyehand/t/controller/goal", ServoGoal(action="hold"), ControllerStatus)
        assert status.message == "hold"
        # the wrong request type is refused by the far side with a reason
        with pytest.raises(RemoteError, match="where ServoGoal was expected"):
            bus.query("eyehand/t/controller/goal", JointCommand(session="test", robot="a", q=[1.0]), ControllerStatus)
        with pytest.raises(QueryTimeout, match="no reply"):
            bus.query("eyehand/t/nobody/home", None, ControllerStatus, timeout=0.3)


def test_liveliness_goes_when_the_process_is_killed(peer, free_port):
    events: list[tuple[str, bool]] = []
    gone = threading.Event()

    def on_change(key, alive):
        events.append((key, alive))
        if not alive:
            gone.set()

    with Bus(BusSettings.loopback(free_port, rig="t"), service="test") as bus:
        bus.watch_alive("eyehand/t/alive/**", on_change)
        assert wait_for(lambda: ("eyehand/t/alive/peer/p1", True) in events)
        t0 = time.monotonic()
        peer.kill()
        assert gone.wait(5.0)
        assert ("eyehand/t/alive/peer/p1", False) in events
        assert time.monotonic() - t0 < 3.0


def test_bad_settings_name_the_problem():
    with pytest.raises(ValueError, match="must start with one of"):
        BusSettings(connect=["127.0.0.1:7447"])
    with pytest.raises(FileNotFoundError, match="known profiles"):
        BusSettings(profile="nope").profile_path()
    with pytest.raises(ValueError, match="rig name"):
        BusSettings(rig="a/b")
