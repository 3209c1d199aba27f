"""The reward service on the bus: frames in, `reward/pair` answers and a monitoring stream out."""

from __future__ import annotations

import logging
import threading

from schemas import Frame, RewardPairQuery, RewardVector
from schemas import keys as K
from services.bus import Bus, BusSettings
from services.reward.config import RewardSettings
from services.reward.engine import RewardEngine
from services.reward.model import TaskFunctionRunner

log = logging.getLogger("eyehand.reward")


def build_engine(settings: RewardSettings) -> RewardEngine:
    runners = {cam: TaskFunctionRunner.from_file(settings.model_for(cam), device=settings.device) for cam in settings.cameras}
    for cam, r in runners.items():
        log.info("camera %s: model %s (task %s, d=%d) on %s", cam, settings.model_for(cam), r.metadata.get("task"), r.d, r.device)
    return RewardEngine(runners, capacity=settings.buffer, wait_s=settings.wait_s)


def serve(settings: RewardSettings, bus_settings: BusSettings, stop: threading.Event, ident: str = "reward") -> None:
    engine = build_engine(settings)
    with Bus(bus_settings, service="reward") as bus:
        rig = bus.rig
        stream = bus.publisher(K.reward_vector(rig))
        first = engine.cameras[0]

        def on_frame(frame: Frame, key: str) -> None:
            engine.add_frame(frame.camera, frame.seq, frame.image())
            if frame.camera == first and frame.seq > settings.stream_gap:
                try:
                    r = engine.reward([first], [frame.seq - settings.stream_gap], [frame.seq])
                except LookupError:
                    return
                stream.put(RewardVector(cameras=[first], seq_a=[frame.seq - settings.stream_gap], seq_b=[frame.seq],
                                        r=[float(x) for x in r], model=engine.model_name))

        for cam in engine.cameras:
            bus.subscribe(K.camera_frame(rig, cam), Frame, on_frame)
        bus.queryable(K.reward_pair(rig), RewardPairQuery, engine.answer)
        bus.declare_alive(ident)
        log.info("reward service up on rig %s, cameras %s", rig, ", ".join(engine.cameras))
        stop.wait()
    log.info("reward service stopped")
