"""Every CLI command gets a subprocess smoke test; the monitor watches a real publisher."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from procs import wait_for

PEER = Path(__file__).resolve().parents[1] / "services" / "bus" / "peer_process.py"


def run_cli(eyehand_cmd, *args, timeout=60, **kw):
    return subprocess.run([*eyehand_cmd, *args], capture_output=True, text=True, timeout=timeout, **kw)


def all_commands() -> dict[str, tuple[str, str]]:
    from tools import cli

    cli.build_parser()  # adds the commands whose modules are present
    return dict(cli.COMMANDS)


def test_help_lists_every_command_with_its_help(eyehand_cmd):
    out = run_cli(eyehand_cmd, "--help")
    assert out.returncode == 0, out.stderr
    listed = dict(re.findall(r"^ {4}(\S+)\s{2,}(.+)$", out.stdout, re.M))  # argparse's sub-command table
    commands = all_commands()
    assert len(commands) >= 14 and {"run", "train", "eval", "demo", "view"} <= set(commands)
    for name, (_module, help_text) in commands.items():
        assert name in listed, f"{name} not listed in:\n{out.stdout}"
        assert help_text.startswith(listed[name].strip()[:40]), (name, listed[name])


@pytest.mark.parametrize("command", sorted(all_commands()))
def test_every_command_answers_help(eyehand_cmd, command):
    out = run_cli(eyehand_cmd, command, "--help")
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith(f"usage: eyehand {command}"), out.stdout[:300]
    assert "-h, --help" in out.stdout and "Traceback" not in out.stderr


def test_run_unknown_service_lists_known_ones(eyehand_cmd):
    out = run_cli(eyehand_cmd, "run", "toaster")
    assert out.returncode == 2
    assert "unknown service 'toaster'" in out.stderr and "router" in out.stderr


def test_schemas_export(eyehand_cmd, tmp_path):
    out = run_cli(eyehand_cmd, "schemas", "export", str(tmp_path / "s"))
    assert out.returncode == 0
    from schemas import MESSAGE_TYPES

    assert sorted(p.name for p in Path(tmp_path / "s").glob("*.schema.json")) == sorted(
        f"{n}.schema.json" for n in MESSAGE_TYPES)


def test_monitor_shows_a_publisher_from_another_process(eyehand_cmd, free_port):
    peer = subprocess.Popen([sys.executable, str(PEER), str(free_port), "mon"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert peer.stdout.readline().strip() == "ready"
        ep = f"tcp/127.0.0.1:{free_port}"
        mon = subprocess.Popen([*eyehand_cmd, "monitor", "eyehand/**", "--duration", "4", "--listen", "tcp/127.0.0.1:0",
                                "--connect", ep], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        wait_line(mon.stderr, "watching")
        peer.stdin.write("go\n")  # the peer publishes once the monitor's subscription has reached it
        peer.stdin.flush()
        out, _ = mon.communicate(timeout=30)
        assert mon.returncode == 0
        line = next(ln for ln in out.splitlines() if ln.startswith("eyehand/mon/robot/arm/command"))
        cols = line.split()
        assert cols[1] == "JointCommand"
        assert cols[3] == "20"  # last seq
        assert cols[-1] == "20"  # 20 garbage payloads rejected
        assert "peer/p1" in out  # liveliness
    finally:
        peer.kill()
        peer.wait(10)


def wait_line(stream, text: str, timeout: float = 60.0) -> str:
    """Read lines until one contains `text` (processes start slowly on a loaded machine)."""
    end = time.monotonic() + timeout
    seen = []
    while time.monotonic() < end:
        line = stream.readline()
        if not line:
            break
        seen.append(line)
        if text in line:
            return line
    raise AssertionError(f"{text!r} not seen; got: {''.join(seen)[-2000:]}")


def test_router_starts_and_stops(eyehand_cmd, free_port):
    env = {**os.environ, "PYTHONFAULTHANDLER": "1"}  # SIGABRT below dumps every thread's stack
    proc = subprocess.Popen([*eyehand_cmd, "run", "router", "--listen", f"tcp/127.0.0.1:{free_port}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        wait_line(proc.stdout, "router up")
        assert proc.poll() is None
        proc.terminate()
        try:
            out, _ = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)
            out, _ = proc.communicate(timeout=10)
            raise AssertionError(f"router did not exit within 30 s of SIGTERM; its stacks:\n{out[-6000:]}") from None
        assert "router stopped" in out
    finally:
        if proc.poll() is None:
            proc.kill()


def test_router_close_is_bounded():
    """A Zenoh close that hangs (seen in the full suite, not reproducible on demand, so a stand-in
    with a blocking close) must not keep a stopped router alive."""
    import threading

    from services.router.__main__ import close_within

    class Closing:
        def __init__(self, hang: bool):
            self.release = threading.Event()
            self.hang = hang

        def close(self):
            if self.hang:
                self.release.wait(5)

    assert close_within(Closing(hang=False), 2.0)
    stuck = Closing(hang=True)
    assert not close_within(stuck, 0.2)
    stuck.release.set()


def test_demos_record_writes_a_live_camera_to_video(eyehand_cmd, free_port, tmp_path):
    import cv2
    import numpy as np

    from services.bus import Bus, BusSettings

    out = tmp_path / "rec.avi"
    rec = subprocess.Popen([*eyehand_cmd, "demos", "record", "--camera", "eyehand/r/camera/main/frame", "--out", str(out),
                            "--frames", "15", "--port", str(free_port), "--rig", "r"], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    with Bus(BusSettings.loopback(free_port, rig="r")) as bus:
        pub = bus.publisher("eyehand/r/camera/main/frame")
        wait_line(rec.stderr, "recording")
        assert wait_for(lambda: pub._pub.matching_status.matching, 30)  # the recorder's subscription is here
        for _ in range(200):
            img = np.zeros((48, 64, 3), np.uint8)
            img[:, :, 0] = 200  # red in RGB
            pub.put_frame("main", img)
            time.sleep(0.03)
            if rec.poll() is not None:
                break
    out_text, _ = rec.communicate(timeout=30)
    assert rec.returncode == 0 and "wrote 15 frames" in out_text
    cap = cv2.VideoCapture(str(out))
    ok, bgr = cap.read()
    assert ok and bgr.shape == (48, 64, 3) and bgr[10, 10, 2] > 150  # red survived RGB -> BGR


def test_bench_bus_prints_ratios_against_bare_zenoh(eyehand_cmd, free_port, tmp_path):
    out = run_cli(eyehand_cmd, "bench", "bus", "--size", "30000", "--round-trips", "20", "--flood", "50",
                  "--port", str(free_port), "--json", str(tmp_path / "b.json"), timeout=180)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "vs fresh" in out.stdout and "vs shm" in out.stdout and "rtt median ms" in out.stdout
    import json

    figures = json.loads((tmp_path / "b.json").read_text())
    assert {"bare-fresh", "bare-cached", "bare-shm", "ours", "ratios"} <= set(figures)
    assert figures["ours"]["delivered"] > 0 and figures["bare-shm"]["delivered"] > 0
    assert figures["ratios"]["rtt_median_ms"]["vs_cached"] > 0 and figures["ratios"]["throughput_fps"]["vs_shm"] > 0


def test_bench_train_times_a_default_run_on_generated_hand_demos(eyehand_cmd):
    out = run_cli(eyehand_cmd, "bench", "train", "--count", "3", "--size", "32", "--epochs", "1", "--threads", "2",
                  timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "antisymmetric" in out.stdout and "samples/s" in out.stdout
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith("training on 3 generated stack_blocks demos (hand)"))
    # train's defaults on generated bare-hand demos: object-centred input with occluders
    assert "focus #" in line and "erase 2" in line, line
