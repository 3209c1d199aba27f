"""The shipped TLS and access-control profiles, end to end: certificates made at test time with
deploy/zenoh/make-certs.sh, a router process on a loopback port, clients in their own processes.

Every process starts in a directory holding ./certs, as the profiles expect.
"""

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from schemas import ControllerStatus, JointCommand
from services.bus import Bus, BusSettings

ROOT = Path(__file__).resolve().parents[2]
PUBLISHER = Path(__file__).with_name("tls_publisher.py")
N = 10

def start_router(eyehand_cmd, workdir: Path, profile: str, port: int) -> subprocess.Popen:
    proc = subprocess.Popen([*eyehand_cmd, "run", "router", "--zenoh-profile", profile, "--listen", f"tls/127.0.0.1:{port}"],
                            cwd=workdir, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    while "router up" not in (line := proc.stdout.readline()):
        assert line, f"router ({profile}) died before it was up"
    return proc


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def publish_from(workdir: Path, profile: str, endpoint: str, name: str) -> None:
    out = subprocess.run([sys.executable, str(PUBLISHER), profile, endpoint, name, str(N)], cwd=workdir,
                         capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "sent", out.stderr


class Inbox:
    def __init__(self):
        self.commands: list[str] = []
        self.statuses: list[str] = []
        self.lock = threading.Lock()

    def listen(self, bus: Bus) -> None:
        bus.subscribe("eyehand/sec/robot/*/command", JointCommand, lambda m, k: self._add(self.commands, m.robot))
        bus.subscribe("eyehand/sec/controller/status", ControllerStatus, lambda m, k: self._add(self.statuses, m.message))

    def _add(self, into: list, value: str) -> None:
        with self.lock:
            into.append(value)

    def wait(self, pred, timeout=5.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if pred(self):
                    return True
            time.sleep(0.02)
        return False


def test_clients_exchange_messages_through_a_tls_router_and_strangers_are_refused(eyehand_cmd, workdir, free_port,
                                                                                   monkeypatch):
    endpoint = f"tls/127.0.0.1:{free_port}"
    router = start_router(eyehand_cmd, workdir, "router-tls", free_port)
    try:
        monkeypatch.chdir(workdir)
        inbox = Inbox()
        with Bus(BusSettings(profile="client-tls", connect=[endpoint], rig="sec"), service="test") as bus:
            inbox.listen(bus)
            publish_from(workdir, "client-tls", endpoint, "client")
            assert inbox.wait(lambda b: len(b.commands) == N and len(b.statuses) == N), (inbox.commands, inbox.statuses)
            assert set(inbox.commands) == {"client"}
        # Mutual TLS: a client without a certificate from our CA does not get in, nor does plain TCP.
        for tweak in ({"transport/link/tls/connect_certificate": None}, {"connect/endpoints": [f"tcp/127.0.0.1:{free_port}"],
                                                                         "transport/link/protocols": ["tcp"]}):
            conf = zenoh.Config.from_file(str(ROOT / "deploy" / "zenoh" / "client-tls.json5"))
            conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
            conf.insert_json5("connect/timeout_ms", "1500")
            conf.insert_json5("connect/exit_on_failure", "true")
            for path, value in tweak.items():
                if value is None:  # drop our identity: no certificate, no key
                    conf.insert_json5(path, "null")
                    conf.insert_json5("transport/link/tls/connect_private_key", "null")
                else:
                    conf.insert_json5(path, str(value).replace("'", '"'))
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                zenoh.open(conf).close()
    finally:
        stop(router)


def test_access_control_lets_only_the_controller_command_the_robot(eyehand_cmd, workdir, free_port, monkeypatch):
    endpoint = f"tls/127.0.0.1:{free_port}"
    router = start_router(eyehand_cmd, workdir, "router-acl", free_port)
    try:
        monkeypatch.chdir(workdir)
        inbox = Inbox()
        # The test listens as an ordinary client (CN=client), as the robot does.
        with Bus(BusSettings(profile="client-tls", connect=[endpoint], rig="sec"), service="robot") as bus:
            inbox.listen(bus)
            publish_from(workdir, "client-tls", endpoint, "intruder")  # CN=client
            publish_from(workdir, "controller-tls", endpoint, "controller")  # CN=controller
            assert inbox.wait(lambda b: b.commands.count("controller") == N and b.statuses.count("intruder") == N)
            time.sleep(0.3)  # anything late from the intruder would have arrived by now
            # The intruder was connected and its statuses went through, but not one of its commands.
            assert inbox.commands == ["controller"] * N
            assert sorted(set(inbox.statuses)) == ["controller", "intruder"]
    finally:
        stop(router)
