"""camera on the bus: publishes frames; the sim source renders each new world state it sees."""

from __future__ import annotations

import logging
import threading
import time

from schemas import WorldState
from schemas import keys as K
from schemas.codec import now_ns
from services.bus import Bus, BusSettings
from services.camera.sources import DeviceSource, SimRenderer, VideoSource, parse_source

log = logging.getLogger("eyehand.camera")


def snapshot_of(ws: WorldState) -> dict:
    n = len(ws.mocap_pos) // 3
    return {
        "spec": {**ws.scene.model_dump(), "carrier": "robot", "hand": None},
        "time": ws.sim_time,
        "qpos": ws.qpos,
        "mocap_pos": [ws.mocap_pos[3 * i : 3 * i + 3] for i in range(n)],
        "mocap_quat": [ws.mocap_quat[4 * i : 4 * i + 4] for i in range(n)],
    }


def serve(source: str, camera: str, fps: float, size: tuple[int, int], noise_std: float, loop: bool,
          bus_settings: BusSettings, stop: threading.Event, hide_carrier: bool = False,
          hide_scene: bool = False) -> None:
    kind, arg = parse_source(source)
    with Bus(bus_settings, service="camera") as bus:
        pub = bus.publisher(K.camera_frame(bus.rig, camera))
        bus.declare_alive(camera)
        bus.publish_health(camera)
        count = 0
        t_start = time.monotonic()
        if kind == "sim":
            latest: list[WorldState | None] = [None]
            fresh = threading.Event()

            def on_world(ws: WorldState, _key: str) -> None:
                latest[0] = ws
                fresh.set()

            bus.subscribe(K.world_state(bus.rig), WorldState, on_world)
            # created in this (the rendering) thread
            renderer = SimRenderer(camera, size[0], size[1], noise_std, hide_carrier=hide_carrier,
                                   hide_scene=hide_scene)
            log.info("camera %s: rendering world state, %dx%d, %s", camera, size[0], size[1],
                     f"at most {fps:g} fps" if fps > 0 else "every world state")
            next_t = 0.0
            try:
                while not stop.is_set():
                    if not fresh.wait(0.1):
                        continue
                    if fps > 0 and time.monotonic() < next_t:
                        time.sleep(max(0.0, next_t - time.monotonic()))
                    fresh.clear()
                    ws = latest[0]
                    t_cap = now_ns()
                    try:
                        img = renderer.render(snapshot_of(ws))
                    except Exception as exc:  # a bad world state must not stop the camera
                        bus.rejects.reject(K.world_state(bus.rig), f"cannot render: {exc}")
                        continue
                    pub.put_frame(camera, img, world_seq=ws.seq, capture_ns=t_cap,
                                  carrier_hidden=hide_carrier or hide_scene, scene_hidden=hide_scene)
                    count += 1
                    next_t = time.monotonic() + (1 / fps if fps > 0 else 0)
            finally:
                renderer.close()
        else:
            src = VideoSource(arg, loop=loop) if kind == "video" else DeviceSource(int(arg), size[0], size[1])
            period = 1 / (fps if fps > 0 else src.fps)
            log.info("camera %s: %s %s at %.1f fps", camera, kind, arg, 1 / period)
            next_t = time.monotonic()
            try:
                while not stop.is_set():
                    img = src.read()
                    if img is None:
                        log.info("camera %s: end of video after %d frames", camera, count)
                        break
                    pub.put_frame(camera, img, capture_ns=now_ns())
                    count += 1
                    next_t += period
                    time.sleep(max(0.0, next_t - time.monotonic()))
            finally:
                src.close()
        dt = time.monotonic() - t_start
        log.info("camera %s stopped: %d frames in %.1f s (%.1f fps)", camera, count, dt, count / max(dt, 1e-9))
