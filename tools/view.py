"""`eyehand view [--camera main] [--port-http 8765]`: a live web page of one rig.

The page shows the latest camera frame as JPEG with overlays drawn on the image (object and goal
markers from the simulator's ground truth, the reward vector as bars, controller phase and step,
pixel and 3D error) and the same figures as HTML text beside it. The page polls `/state.json` and
`/frame.jpg`; `/stream.mjpg` is an MJPEG stream of the same images for players that prefer one.
Standard library HTTP server, bound to 127.0.0.1 unless `--host` says otherwise.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import urlsplit

import cv2
import numpy as np

from schemas import ControllerStatus, Frame, RewardVector, WorldState
from schemas import keys as K
from schemas.tasks import ERROR_IMAGE_SIZE, SUCCESS_PX  # ground truth is measured in this `main` image
from services.bus import Bus, add_bus_arguments, bus_settings_from_args
from services.runtime import stop_on_signals
from tools.view_page import PAGE

log = logging.getLogger("eyehand.view")

STALE_S = 2.0


class ViewError(ValueError):
    """A view setting is out of range."""


@dataclass
class _Latest:
    msg: object | None = None
    t: float = 0.0  # arrival time on the view's clock
    count: int = 0


@dataclass
class ViewState:
    """What the page shows, fed by bus callbacks (any thread) and read by HTTP handlers (others)."""

    camera: str
    rig: str = "default"
    clock: Callable[[], float] = time.monotonic
    frame: _Latest = field(default_factory=_Latest)
    reward: _Latest = field(default_factory=_Latest)
    status: _Latest = field(default_factory=_Latest)
    world: _Latest = field(default_factory=_Latest)

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._jpeg_key: tuple | None = None
        self._jpeg: bytes | None = None

    def _put(self, slot: _Latest, msg: object) -> None:
        with self._changed:
            slot.msg, slot.t = msg, self.clock()
            slot.count += 1
            self._changed.notify_all()

    def on_frame(self, frame: Frame, _key: str = "") -> None:
        # The Frame keeps its payload alive: its pixels are a view into it, no copy here.
        self._put(self.frame, frame)

    def on_reward(self, msg: RewardVector, _key: str = "") -> None:
        self._put(self.reward, msg)

    def on_status(self, msg: ControllerStatus, _key: str = "") -> None:
        self._put(self.status, msg)

    def on_world(self, msg: WorldState, _key: str = "") -> None:
        self._put(self.world, msg)

    def wait_frame(self, after_seq: int, timeout: float) -> bool:
        """Block until a frame newer than `after_seq` arrived (MJPEG stream)."""
        with self._changed:
            return self._changed.wait_for(lambda: self.frame.msg is not None and self.frame.msg.seq != after_seq, timeout)

    def snapshot(self) -> dict:
        """Everything the page shows, JSON-ready; ages in seconds, None for what never came."""
        with self._lock:
            now = self.clock()
            f, r, s, w = self.frame, self.reward, self.status, self.world

            def age(slot: _Latest) -> float | None:
                return round(now - slot.t, 3) if slot.msg is not None else None

            out: dict = {"rig": self.rig, "camera": self.camera, "stale_s": STALE_S,
                         "frame": None, "reward": None, "controller": None, "truth": None}
            if f.msg is not None:
                fm: Frame = f.msg
                out["frame"] = {"seq": fm.seq, "width": fm.width, "height": fm.height, "world_seq": fm.world_seq,
                                "count": f.count, "age_s": age(f)}
            if r.msg is not None:
                rm: RewardVector = r.msg
                vec = [float(x) for x in rm.r]
                out["reward"] = {"r": vec, "mean": float(np.mean(vec)) if vec else None, "cameras": rm.cameras,
                                 "seq_a": rm.seq_a, "seq_b": rm.seq_b, "model": rm.model, "age_s": age(r)}
            if s.msg is not None:
                sm: ControllerStatus = s.msg
                out["controller"] = {"phase": sm.phase, "step": sm.step, "robot": sm.robot, "task_function": sm.task_function,
                                     "reestimates": sm.reestimates, "last_reward": list(sm.last_reward),
                                     "stop_reason": sm.stop_reason, "message": sm.message, "age_s": age(s)}
            if w.msg is not None:
                wm: WorldState = w.msg
                out["truth"] = {"pixel_error": wm.pixel_error, "error_3d_m": wm.error_3d_m, "object_px": list(wm.object_px),
                                "goal_px": list(wm.goal_px), "sim_time": wm.sim_time, "age_s": age(w)}
            return out

    def jpeg(self, quality: int = 80) -> bytes | None:
        """The latest frame with overlays, JPEG; cached until a frame or overlay changes."""
        with self._lock:
            fm = self.frame.msg
            if fm is None:
                return None
            key = (fm.seq, self.reward.count, self.status.count, self.world.count, quality)
            if key == self._jpeg_key:
                return self._jpeg
        snap = self.snapshot()
        img = draw_overlay(fm.image(), snap, show_truth_markers=self.camera == "main")
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise RuntimeError("OpenCV could not encode the frame as JPEG")
        data = buf.tobytes()
        with self._lock:
            self._jpeg_key, self._jpeg = key, data
        return data


def _fmt_vec(v: list[float]) -> str:
    return "[" + " ".join(f"{x:+.2f}" for x in v) + "]"


def overlay_lines(snap: dict) -> list[str]:
    """The text drawn on the image (and tested as such): one fact per line."""
    lines = []
    f = snap.get("frame")
    lines.append(f"{snap['rig']}/{snap['camera']}  frame {f['seq']}" if f else f"{snap['rig']}/{snap['camera']}  no frame")
    c = snap.get("controller")
    if c:
        stale = " (stale)" if c["age_s"] is not None and c["age_s"] > STALE_S else ""
        lines.append(f"phase {c['phase']}  step {c['step']}{stale}")
    else:
        lines.append("controller: no status")
    r = snap.get("reward")
    if r:
        lines.append(f"R {_fmt_vec(r['r'])}  mean {r['mean']:+.3f}")
    else:
        lines.append("reward: none")
    t = snap.get("truth")
    if t and t["pixel_error"] is not None:
        e3 = f"  3D {t['error_3d_m'] * 100:.1f} cm" if t["error_3d_m"] is not None else ""
        lines.append(f"pixel error {t['pixel_error']:.1f} px{e3}")
    return lines


def draw_overlay(image_rgb: np.ndarray, snap: dict, *, show_truth_markers: bool = True) -> np.ndarray:
    """BGR image for cv2.imencode: the frame with text, reward bars and ground-truth markers."""
    if image_rgb.ndim == 3 and image_rgb.shape[2] == 1:
        img = cv2.cvtColor(image_rgb, cv2.COLOR_GRAY2BGR)
    elif image_rgb.ndim == 2:
        img = cv2.cvtColor(image_rgb, cv2.COLOR_GRAY2BGR)
    else:
        img = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)
    h, w = img.shape[:2]
    scale = max(0.35, min(w, h) / 900)
    thick = 1 if scale < 0.6 else 2
    t = snap.get("truth")
    if show_truth_markers and t and len(t["object_px"]) == 2 and len(t["goal_px"]) == 2:
        s = w / ERROR_IMAGE_SIZE
        ob = (int(round(t["object_px"][0] * s)), int(round(t["object_px"][1] * s)))
        go = (int(round(t["goal_px"][0] * s)), int(round(t["goal_px"][1] * s)))
        ok = t["pixel_error"] is not None and t["pixel_error"] < SUCCESS_PX
        cv2.line(img, ob, go, (0, 255, 255), 1, cv2.LINE_AA)
        cv2.circle(img, ob, max(4, int(8 * scale)), (0, 200, 0) if ok else (0, 0, 255), thick, cv2.LINE_AA)
        cv2.drawMarker(img, go, (255, 255, 0), cv2.MARKER_CROSS, max(8, int(16 * scale)), thick, cv2.LINE_AA)
    # Text on a dark band so it reads on any scene.
    lines = overlay_lines(snap)
    lh = int(22 * scale) + 4
    band = img[: lh * len(lines) + 6].astype(np.float32)
    img[: lh * len(lines) + 6] = (band * 0.45).astype(np.uint8)
    for i, line in enumerate(lines):
        cv2.putText(img, line, (6, lh * (i + 1)), cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale, (255, 255, 255), thick, cv2.LINE_AA)
    r = snap.get("reward")
    if r and r["r"]:
        # One bar per reward component, centred at zero: green up, red down.
        n = len(r["r"])
        bw = max(4, min(30, w // (3 * n)))
        base, half = h - 8 - int(40 * scale), int(40 * scale)
        cv2.line(img, (6, base), (6 + n * (bw + 4), base), (200, 200, 200), 1)
        for i, x in enumerate(r["r"]):
            x0 = 8 + i * (bw + 4)
            y = base - int(round(float(np.clip(x, -1, 1)) * half))
            cv2.rectangle(img, (x0, min(base, y)), (x0 + bw, max(base, y)), (0, 200, 0) if x >= 0 else (0, 0, 230), -1)
    return img


def make_handler(state: ViewState, quality: int, poll_ms: int, mjpeg_fps: float) -> type[BaseHTTPRequestHandler]:
    page = (PAGE % {"poll_ms": poll_ms, "success_px": SUCCESS_PX}).encode()

    class Handler(BaseHTTPRequestHandler):
        server_version = "eyehand-view"

        def log_message(self, fmt: str, *args) -> None:  # the default writes every request to stderr
            log.debug("%s %s", self.address_string(), fmt % args)

        def _send(self, code: int, ctype: str, body: bytes) -> None:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def do_GET(self) -> None:  # noqa: N802 (http.server's name)
            path = urlsplit(self.path).path
            try:
                if path in ("/", "/index.html"):
                    self._send(200, "text/html; charset=utf-8", page)
                elif path == "/state.json":
                    self._send(200, "application/json", json.dumps(state.snapshot()).encode())
                elif path == "/frame.jpg":
                    data = state.jpeg(quality)
                    if data is None:
                        self._send(HTTPStatus.SERVICE_UNAVAILABLE, "text/plain",
                                   f"no frame yet on {K.camera_frame(state.rig, state.camera)}\n".encode())
                    else:
                        self._send(200, "image/jpeg", data)
                elif path == "/stream.mjpg":
                    self._stream()
                elif path == "/healthz":
                    self._send(200, "text/plain", b"ok\n")
                else:
                    self._send(404, "text/plain", b"not found: try / /state.json /frame.jpg /stream.mjpg\n")
            except (BrokenPipeError, ConnectionResetError):
                pass  # the browser went away mid-answer: nothing to tell it

        def _stream(self) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            seq, period = -1, 1.0 / mjpeg_fps
            while not getattr(self.server, "stopping", False):
                if not state.wait_frame(seq, 1.0):
                    continue
                data = state.jpeg(quality)
                seq = state.frame.msg.seq
                self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: "
                                 + str(len(data)).encode() + b"\r\n\r\n" + data + b"\r\n")
                time.sleep(period)

    return Handler


class ViewServer:
    """The HTTP server in a daemon thread; `url` is where to point a browser."""

    def __init__(self, state: ViewState, host: str = "127.0.0.1", port: int = 8765, *, quality: int = 80,
                 poll_ms: int = 200, mjpeg_fps: float = 15.0):
        self.httpd = ThreadingHTTPServer((host, port), make_handler(state, quality, poll_ms, mjpeg_fps))
        self.httpd.daemon_threads = True
        self.httpd.stopping = False
        self._thread = threading.Thread(target=self.httpd.serve_forever, name="view-http", daemon=True)

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host}:{port}/"

    def __enter__(self) -> ViewServer:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.stopping = True
        self.httpd.shutdown()
        self.httpd.server_close()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[0] + " Open the printed URL in a browser."
    parser.add_argument("--camera", default="main", help="camera to show (default: %(default)s)")
    parser.add_argument("--port-http", type=int, default=8765, help="HTTP port of the page; 0 picks a free one (default: %(default)s)")
    parser.add_argument("--host", default="127.0.0.1", help="address to bind; 0.0.0.0 shows the page to the network (default: %(default)s)")
    parser.add_argument("--quality", type=int, default=80, help="JPEG quality 10..100 (default: %(default)s)")
    parser.add_argument("--poll-ms", type=int, default=200, help="how often the page refreshes, 50..10000 ms (default: %(default)s)")
    parser.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: until Ctrl-C)")
    add_bus_arguments(parser)


def _check(args: argparse.Namespace) -> None:
    K.check_name("camera", args.camera)
    if not 0 <= args.port_http <= 65535:
        raise ViewError(f"--port-http {args.port_http} is out of range 0..65535")
    if not 10 <= args.quality <= 100:
        raise ViewError(f"--quality {args.quality} is out of range 10..100")
    if not 50 <= args.poll_ms <= 10_000:
        raise ViewError(f"--poll-ms {args.poll_ms} is out of range 50..10000")
    if args.duration < 0:
        raise ViewError(f"--duration {args.duration} must be >= 0")


def run(args: argparse.Namespace) -> int:
    try:
        _check(args)
        bus_settings = bus_settings_from_args(args)
    except ValueError as exc:
        print(f"eyehand view: {exc}", file=sys.stderr)
        return 2
    state = ViewState(camera=args.camera, rig=bus_settings.rig)
    stop = threading.Event()
    try:
        server = ViewServer(state, args.host, args.port_http, quality=args.quality, poll_ms=args.poll_ms)
    except OSError as exc:
        print(f"eyehand view: cannot listen on {args.host}:{args.port_http}: {exc}", file=sys.stderr)
        return 2
    stop_on_signals(stop)
    rig = bus_settings.rig
    with Bus(bus_settings, service="view") as bus, server:
        bus.subscribe(K.camera_frame(rig, args.camera), Frame, state.on_frame)
        bus.subscribe(K.reward_vector(rig), RewardVector, state.on_reward)
        bus.subscribe(K.controller_status(rig), ControllerStatus, state.on_status)
        bus.subscribe(K.world_state(rig), WorldState, state.on_world)
        print(f"eyehand view: {server.url} (rig {rig}, camera {args.camera})", flush=True)
        end = time.monotonic() + args.duration if args.duration > 0 else float("inf")
        while not stop.wait(0.2) and time.monotonic() < end:
            pass
    print(f"eyehand view: stopped; seen {state.frame.count} frames, {state.reward.count} reward vectors, "
          f"{state.status.count} controller statuses, {state.world.count} world states", flush=True)
    return 0


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="eyehand view")
    add_arguments(_p)
    raise SystemExit(run(_p.parse_args()))
