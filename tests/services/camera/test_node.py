"""The camera as a process: renders world state exactly, plays video files, fails clearly."""

import cv2
import numpy as np
from procs import wait_for

from schemas import Frame, SceneRef, WorldState
from schemas import keys as K
from services.bus import Bus, BusSettings


def _frame_of_world(procs, spec, *camera_args):
    """Start a sim camera with `camera_args`, send it the world state of `spec`; (its frame, the
    world-state message, the snapshot sent)."""
    from services.scene import World

    procs.start("camera", "run", "camera", "--source", "sim", "--fps", "0", "--size", "96", "96", *camera_args)
    snap = World(spec).snapshot()
    got: list[Frame] = []
    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        bus.subscribe(K.camera_frame(bus.rig, "main"), Frame, lambda f, k: got.append(f))
        assert wait_for(lambda: bus.alive_now(K.alive_of(bus.rig, "camera")), 30), procs.log("camera")
        pub = bus.publisher(K.world_state(bus.rig))
        sent = {}
        # sent again each second until a frame comes: a put before the publisher's route to the
        # camera is up is lost, and on a loaded machine the first render (scene build, EGL) is slow
        for _ in range(60):
            ws = pub.put(WorldState(scene=SceneRef(robot=spec.robot, task=spec.task, seed=spec.seed), sim_time=0.0,
                                    qpos=snap["qpos"], mocap_pos=[x for p in snap["mocap_pos"] for x in p],
                                    mocap_quat=[x for p in snap["mocap_quat"] for x in p]))
            sent[ws.seq] = ws
            if wait_for(lambda: got, 1.0):
                break
        assert got, procs.log("camera")
    return got[0], sent.get(got[0].world_seq), snap


def test_sim_camera_renders_the_world_state_it_is_sent(procs):
    from services.scene import Renderer, SceneSpec

    spec = SceneSpec(robot="gantry3", task="stack_blocks", seed=3)
    frame, ws, snap = _frame_of_world(procs, spec)
    assert frame.world_seq == ws.seq and (frame.width, frame.height) == (96, 96) and not frame.carrier_hidden
    expected = Renderer(spec, width=96, height=96).render(snap)
    assert np.abs(frame.image().astype(int) - expected.astype(int)).mean() < 1.0


def test_sim_camera_hides_the_robot_when_asked_and_says_so(procs):
    from services.scene import Renderer, SceneSpec

    spec = SceneSpec(robot="arm6", task="plug_in", seed=3)
    frame, _, snap = _frame_of_world(procs, spec, "--hide-carrier")
    with Renderer(spec, width=96, height=96) as r:
        hidden, shown = r.render(snap, hide_carrier=True), r.render(snap)
    assert frame.carrier_hidden and np.array_equal(frame.image(), hidden) and not np.array_equal(hidden, shown)


def test_sim_camera_hides_the_scene_when_asked_and_says_so(procs):
    from services.scene import Renderer, SceneSpec

    spec = SceneSpec(robot="arm6", task="plug_in", seed=3)
    frame, _, snap = _frame_of_world(procs, spec, "--hide-scene")
    with Renderer(spec, width=96, height=96) as r:
        hidden = r.render(snap, hide_scene=True)
    assert frame.carrier_hidden and frame.scene_hidden and np.array_equal(frame.image(), hidden)


def test_hide_carrier_needs_the_sim_source(procs, tmp_path):
    p = procs.start("cam", "run", "camera", "--source", f"video:{tmp_path}/x.mp4", "--hide-carrier")
    assert p.wait(60) == 2 and "--hide-carrier needs --source sim" in procs.log("cam")


def test_video_source_plays_a_file(procs, tmp_path):
    path = tmp_path / "clip.avi"
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    for i in range(12):
        img = np.zeros((48, 64, 3), np.uint8)
        img[:, : 4 * i + 4] = (0, 0, 255)  # BGR red bar growing
        out.write(img)
    out.release()
    got: list[Frame] = []

    def widths() -> set[int]:  # the red bar's width in each frame that arrived: which of the file's frames
        return {int((f.image()[24, :, 0] > 128).sum()) for f in list(got)}

    with Bus(BusSettings.loopback(procs.port, rig=procs.rig)) as bus:
        bus.subscribe(K.camera_frame(bus.rig, "main"), Frame, lambda f, k: got.append(f))
        # looped, so frames sent before this subscription reached the camera come round again: wait
        # until every frame of the file has arrived, whenever the subscription reached the camera
        procs.start("camera", "run", "camera", "--source", f"video:{path}", "--fps", "60", "--loop")
        assert wait_for(lambda: len(widths()) >= 12, 30), (sorted(widths()), procs.log("camera"))
    assert widths() == {4 * i + 4 for i in range(12)}
    img = got[-1].image()
    assert img.shape == (48, 64, 3) and img[24, 2, 0] > 200 and img[24, 2, 2] < 60  # RGB on the wire


def test_bad_sources_fail_with_a_clear_message(procs, tmp_path):
    p = procs.start("cam1", "run", "camera", "--source", f"video:{tmp_path}/missing.mp4")
    assert p.wait(60) == 2 and "does not exist" in procs.log("cam1")
    p = procs.start("cam2", "run", "camera", "--source", "webcam")
    assert p.wait(60) == 2 and "invalid" in procs.log("cam2")
