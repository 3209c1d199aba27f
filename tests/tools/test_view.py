"""eyehand view: overlay logic, the HTTP endpoints, and the page in a real headless chromium.

The browser test runs the view as its own process (`eyehand view`), publishes frames, reward
vectors, controller status and world state from this process, and has Debian's chromium dump
the page's DOM and take a screenshot of it.
"""

import json
import shutil
import socket
import subprocess
import tempfile
import threading
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest
from procs import wait_for

from schemas import ControllerStatus, Frame, RewardVector, SceneRef, WorldState, encode_frame
from schemas import keys as K
from schemas.codec import decode
from services.bus import Bus, BusSettings
from tools.view import ViewServer, ViewState, draw_overlay, overlay_lines

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
RGB = (0, 0, 200)  # the test frame's colour: blue in RGB, found again in the screenshot


def _frame(seq: int, w: int = 290, h: int = 290) -> Frame:
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = RGB
    return decode(encode_frame("main", img, seq=seq), Frame)


def _world() -> WorldState:
    return WorldState(scene=SceneRef(robot="arm6", task="stack_blocks"), sim_time=1.0, qpos=[0.0],
                      object_px=[200.0, 300.0], goal_px=[300.0, 350.0], pixel_error=111.8, error_3d_m=0.042)


def _http_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str) -> tuple[int, str, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            return r.status, r.headers["Content-Type"], r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers["Content-Type"], e.read()


def test_overlay_says_what_it_shows_and_marks_truth():
    clock = [100.0]
    st = ViewState(camera="main", rig="r1", clock=lambda: clock[0])
    assert overlay_lines(st.snapshot()) == ["r1/main  no frame", "controller: no status", "reward: none"]
    st.on_frame(_frame(7))
    st.on_status(ControllerStatus(phase="estimating", step=3))
    st.on_reward(RewardVector(cameras=["main"], seq_a=[5], seq_b=[7], r=[0.5, -0.25]))
    st.on_world(_world())
    clock[0] += 3.0  # older than STALE_S: the status line says so
    lines = overlay_lines(st.snapshot())
    assert lines == ["r1/main  frame 7", "phase estimating  step 3 (stale)", "R [+0.50 -0.25]  mean +0.125",
                     "pixel error 111.8 px  3D 4.2 cm"]
    img = draw_overlay(_frame(7).image(), st.snapshot())
    assert img.shape == (290, 290, 3)
    # object at (200, 300) px of the 580 image -> (100, 150) here: a red (BGR) ring, since 111.8 px is no success
    ring = img[150 - 6 : 150 + 7, 100 - 6 : 100 + 7].reshape(-1, 3)
    assert np.any((ring[:, 2] > 200) & (ring[:, 0] < 80))
    untouched = img[200, 250]  # far from text, bars and markers: still the frame's colour (BGR)
    assert tuple(untouched) == (RGB[2], RGB[1], RGB[0])
    mono = draw_overlay(np.full((60, 80, 1), 90, np.uint8), st.snapshot())  # a gray camera draws too
    assert mono.shape == (60, 80, 3) and tuple(mono[59, 79]) == (90, 90, 90)


def test_http_endpoints_serve_state_frames_and_say_when_there_is_none():
    st = ViewState(camera="main", rig="r1")
    with ViewServer(st, port=0) as srv:
        code, _, body = _get(srv.url + "frame.jpg")
        assert code == 503 and b"no frame yet on eyehand/r1/camera/main/frame" in body
        st.on_frame(_frame(1, 160, 120))
        st.on_status(ControllerStatus(phase="servoing", step=12))
        code, ctype, body = _get(srv.url + "frame.jpg")
        assert code == 200 and ctype == "image/jpeg"
        assert cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR).shape == (120, 160, 3)
        code, _, body = _get(srv.url + "state.json")
        s = json.loads(body)
        assert s["frame"]["seq"] == 1 and s["controller"] == {**s["controller"], "phase": "servoing", "step": 12}
        assert s["reward"] is None and s["truth"] is None
        code, ctype, body = _get(srv.url)
        assert code == 200 and ctype.startswith("text/html") and b'id="pixel-error"' in body
        assert _get(srv.url + "nope")[0] == 404
        # MJPEG: the first part arrives as a JPEG
        with urllib.request.urlopen(srv.url + "stream.mjpg", timeout=5) as r:
            assert r.headers["Content-Type"].startswith("multipart/x-mixed-replace")
            head = r.read(200)
            assert head.startswith(b"--frame\r\nContent-Type: image/jpeg") and b"\xff\xd8" in head


def test_bad_settings_are_one_clear_line(eyehand_cmd):
    out = subprocess.run([*eyehand_cmd, "view", "--quality", "5"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--quality 5 is out of range 10..100" in out.stderr


def _chromium(url: str, *extra: str) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-dev-shm-usage",
             f"--user-data-dir={profile}", "--virtual-time-budget=3000", *extra, url],
            capture_output=True, text=True, timeout=90)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (Debian: apt-get install -y chromium)")
def test_page_in_headless_chromium_shows_frames_rewards_phase_and_errors(procs, eyehand_cmd, tmp_path):
    http = _http_port()
    view = procs.start("view", "view", "--port-http", str(http), "--camera", "main")
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        rig = bus.rig
        fp, sp = bus.publisher(K.camera_frame(rig, "main")), bus.publisher(K.controller_status(rig))
        rp, wp = bus.publisher(K.reward_vector(rig)), bus.publisher(K.world_state(rig))
        img = np.zeros((290, 290, 3), np.uint8)
        img[:] = RGB
        stop = threading.Event()

        def publish() -> None:
            step = 0
            while not stop.wait(0.05):
                step += 1
                fp.put_frame("main", img)
                sp.put(ControllerStatus(phase="servoing", step=step, robot="arm6"))
                rp.put(RewardVector(cameras=["main"], seq_a=[1], seq_b=[3], r=[0.25, -0.5, 0.75]))
                wp.put(_world())

        pub = threading.Thread(target=publish, daemon=True)
        pub.start()
        try:
            url = f"http://127.0.0.1:{http}/"
            assert wait_for(lambda: _ready(url), 30), procs.log("view")
            dom = _chromium(url, "--dump-dom")
            assert dom.returncode == 0, dom.stderr[-2000:]
            html = dom.stdout
            assert '<td id="phase">servoing</td>' in html
            assert '<td id="robot">arm6</td>' in html
            assert '<td id="reward">[+0.250 -0.500 +0.750]</td>' in html
            assert '<td id="reward-mean">+0.167</td>' in html
            assert 'id="pixel-error" class="bad">111.8 px</td>' in html
            assert '<td id="error-3d">4.2 cm</td>' in html
            step = int(html.split('<td id="step">')[1].split("<")[0])
            assert step >= 1
            # the <img> loaded a frame the server encoded (its onload wrote these)
            tag = html.split('<img id="frame"')[1].split(">")[0]
            assert 'data-width="290"' in tag and 'data-loaded="' in tag
            shot = tmp_path / "view.png"
            res = _chromium(url, "--window-size=900,600", f"--screenshot={shot}")
            assert res.returncode == 0 and shot.is_file(), res.stderr[-2000:]
            png = cv2.imread(str(shot))  # BGR
            frame_px = np.all(np.abs(png.astype(int) - (RGB[2], RGB[1], RGB[0])) < 12, axis=2).sum()
            assert frame_px > 0.6 * 290 * 290, f"the frame shows on {frame_px} px of the screenshot only"
        finally:
            stop.set()
            pub.join(5)
    assert view.poll() is None, procs.log("view")


def _ready(url: str) -> bool:
    try:
        return _get(url + "state.json")[0] == 200 and json.loads(_get(url + "state.json")[2])["frame"] is not None
    except OSError:
        return False
