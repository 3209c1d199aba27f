"""The reward service on the bus: frames in, `reward/pair` answers and a monitoring stream out.

One process can serve a fleet: several rigs, each in its own key namespace with its own frame
rings, sharing the loaded models (one GPU host for many robot cells).
"""

from __future__ import annotations

import logging
import threading

from schemas import Frame, RewardPairQuery, RewardVector
from schemas import keys as K
from services.bus import Bus, BusSettings
from services.reward.batch import Batcher
from services.reward.config import RewardSettings
from services.reward.engine import RewardEngine, run_jobs
from services.reward.model import Runner, open_runner

log = logging.getLogger("eyehand.reward")


def load_runners(settings: RewardSettings) -> dict[str, Runner]:
    runners = {cam: open_runner(settings.model_for(cam), device=settings.device) for cam in settings.cameras}
    for cam, r in runners.items():
        log.info("camera %s: model %s (task %s, d=%d) on %s", cam, settings.model_for(cam), r.metadata.get("task"), r.d, r.device)
    return runners


def build_engine(settings: RewardSettings, runners: dict[str, Runner] | None = None,
                 batcher: Batcher | None = None) -> RewardEngine:
    """One rig's engine; pass `runners` to share models already loaded and `batcher` to share the
    batches (a fleet)."""
    return RewardEngine(runners or load_runners(settings), capacity=settings.buffer, wait_s=settings.wait_s,
                        batcher=batcher)


def make_batcher(settings: RewardSettings) -> Batcher:
    return Batcher(run_jobs, settings.batch_window_ms / 1e3, settings.batch_max, name="reward-batch")


def wire_rig(bus: Bus, rig: str, engine: RewardEngine, settings: RewardSettings) -> None:
    """Subscribe `rig`'s frames into `engine`, answer its pair queries, stream its vectors."""
    stream = bus.publisher(K.reward_vector(rig))
    first = engine.cameras[0]
    stream_gap = settings.stream_gap

    def on_frame(frame: Frame, key: str) -> None:
        try:
            engine.add_frame(frame.camera, frame.seq, frame.image(), frame.carrier_hidden, frame.scene_hidden)
        except ValueError as exc:  # a frame this camera's model cannot score: counted, named, not kept
            bus.rejects.reject(key, str(exc), reason="unusable_frame")
            return
        if frame.camera == first and frame.seq > stream_gap:
            a, b = frame.seq - stream_gap, frame.seq
            engine.stream(first, b, stream_gap, lambda r: stream.put(
                RewardVector(cameras=[first], seq_a=[a], seq_b=[b], r=[float(x) for x in r], model=engine.model_name)))

    for cam in engine.cameras:
        bus.subscribe(K.camera_frame(rig, cam), Frame, on_frame)
    # Queries are answered by threads of their own, never on the Zenoh threads that deliver frames.
    bus.queryable(K.reward_pair(rig), RewardPairQuery, engine.answer, workers=settings.query_workers,
                  backlog=settings.query_backlog, triage=engine.triage, slow_workers=settings.wait_workers,
                  slow_backlog=settings.wait_backlog)


def serve(settings: RewardSettings, bus_settings: BusSettings, stop: threading.Event, ident: str = "reward") -> None:
    if settings.threads:
        import torch

        torch.set_num_threads(settings.threads)
    runners = load_runners(settings)
    rigs = settings.rigs or [bus_settings.rig]
    batcher = make_batcher(settings)  # one for all rigs: their frames go through the network together
    engines = {rig: build_engine(settings, runners, batcher) for rig in rigs}
    with Bus(bus_settings, service="reward") as bus:
        tokens = []
        try:
            for rig, engine in engines.items():
                wire_rig(bus, rig, engine, settings)
                if rig == bus.rig:
                    bus.declare_alive(ident)
                else:  # Bus.declare_alive announces only under the bus's own rig
                    tokens.append(bus.session.liveliness().declare_token(K.alive(rig, "reward", ident)))
            bus.publish_health(ident)
            log.info("reward service up on %s %s, cameras %s, batch window %g ms", "rig" if len(rigs) == 1 else "rigs",
                     ", ".join(rigs), ", ".join(runners), settings.batch_window_ms)
            stop.wait()
        finally:
            for token in tokens:
                token.undeclare()
            batcher.close()
    log.info("reward service stopped")
