"""robot-sim on the bus: commands in; joint state, world state, info and liveliness out.

One thread owns the MuJoCo world (the main loop); Zenoh callbacks only queue commands.
Clocks: `lockstep` settles each command at once and reports it (evaluation, as fast as the
machine allows); `realtime` steps physics at wall speed and publishes at fixed rates.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time

import numpy as np

from schemas import JointCommand, JointState, RobotInfo, SceneRef, SimReset, WorldState
from schemas import keys as K
from schemas.codec import now_ns
from services.bus import Bus, BusSettings, QueryRefused
from services.robot_sim.config import RobotSimSettings
from services.robot_sim.safety import CommandGate, CommandRejected

log = logging.getLogger("eyehand.robot_sim")
SETTLE_TOL = 2e-4
SETTLE_VEL = 5e-3


def pixel_truth(err) -> dict:
    """The ground-truth fields of a WorldState from the scene's task errors. A point behind the main
    camera has no pixel position (scene.project gives NaN): the state then carries no pixel fields
    (pixel_error None, which every judge counts as a miss) instead of failing validation, which took
    the whole service down when a servo swung the object behind the camera."""
    px = [*err.object_px, *err.goal_px, err.pixel]
    seen = all(math.isfinite(x) for x in px)
    return {"object_px": list(err.object_px) if seen else [], "goal_px": list(err.goal_px) if seen else [],
            "pixel_error": err.pixel if seen else None, "error_3d_m": err.metric_m if math.isfinite(err.metric_m) else None}


class RobotSimNode:
    def __init__(self, settings: RobotSimSettings, bus: Bus):
        from services.scene import SceneSpec, World

        self.s = settings
        self.bus = bus
        self.world = World(SceneSpec(robot=settings.robot, task=settings.task, variation=settings.variation,
                                     seed=settings.seed))
        self.id = settings.robot_id()
        self.gate = CommandGate(self.id, self.world.lower, self.world.upper, settings.max_step, settings.max_command_age_s,
                                settings.watchdog_s, clock_ns=now_ns, handover_s=settings.handover_s,
                                max_skew_s=settings.max_clock_skew_s)
        self.commands: queue.Queue[JointCommand | SimReset] = queue.Queue(maxsize=1000)
        self.reset_done = threading.Condition()
        self.resets = 0
        rig = bus.rig
        self.pub_state = bus.publisher(K.robot_state(rig, self.id))
        self.pub_world = bus.publisher(K.world_state(rig))
        self.applied_seq = -1
        self.clamped = False
        self.holding = False
        self.settled = True
        self.settled_ns = now_ns()
        self.world_seq = -1
        self.max_step = [settings.max_step] * self.world.dof
        self.command_key = K.robot_command(rig, self.id)
        bus.subscribe(self.command_key, JointCommand, self._on_command)
        bus.queryable(K.robot_info(rig, self.id), None, lambda _req: self.info())
        # A reset waits for the main loop: a worker answers it, never a Zenoh thread.
        bus.queryable(K.robot_reset(rig, self.id), SimReset, self._on_reset, workers=1, backlog=4)

    # -- callbacks (Zenoh threads) ---------------------------------------------------------
    def _on_command(self, cmd: JointCommand, key: str) -> None:
        try:
            self.commands.put_nowait(cmd)
        except queue.Full:
            self.bus.rejects.reject(key, "command queue full (1000): robot loop is not keeping up")

    def _on_reset(self, req: SimReset) -> JointState:
        """Queued like a command (the main loop owns the world); answered once it is done."""
        if not self.s.allow_reset:
            raise QueryRefused("reset is disabled on this robot (start robot-sim with --allow-reset to allow it)")
        with self.reset_done:
            target = self.resets + 1
            self.commands.put(req)
            if not self.reset_done.wait_for(lambda: self.resets >= target, timeout=10):
                raise TimeoutError("robot loop did not perform the reset within 10 s")
        return self._state_msg()

    def _reset(self, req: SimReset) -> None:
        self.world.reset(req.seed)
        self.applied_seq = -1
        self.gate.release()  # no owner, no motion before the next valid command
        self.clamped = self.holding = False
        self.settled, self.settled_ns = True, now_ns()
        self.publish_world()
        self.publish_state()
        with self.reset_done:
            self.resets += 1
            self.reset_done.notify_all()

    def info(self) -> RobotInfo:
        w = self.world
        return RobotInfo(robot=self.id, model=w.robot.name, dof=w.dof, joint_names=list(w.joint_names),
                         lower=w.lower.tolist(), upper=w.upper.tolist(), max_step=self.max_step,
                         task_joints=list(w.task.controlled_joints), task=self.s.task, task_dof=w.task.dof,
                         watchdog_s=self.s.watchdog_s if self.s.clock == "realtime" else 0.0)

    # -- publishing ------------------------------------------------------------------------
    def publish_world(self) -> None:
        snap = self.world.snapshot()
        err = self.world.errors()
        msg = WorldState(scene=SceneRef(robot=self.s.robot, task=self.s.task, variation=self.s.variation, seed=self.s.seed),
                         sim_time=max(snap["time"], 0.0), qpos=snap["qpos"], mocap_pos=[x for p in snap["mocap_pos"] for x in p],
                         mocap_quat=[x for p in snap["mocap_quat"] for x in p], **pixel_truth(err))
        self.world_seq = self.pub_world.put(msg).seq

    def _state_msg(self) -> JointState:
        w = self.world
        return JointState(robot=self.id, names=list(w.joint_names), q=w.q.tolist(), target=w.target.tolist(),
                          applied_seq=self.applied_seq, session=self.gate.session, settled=self.settled, settled_ns=self.settled_ns,
                          clamped=self.clamped, holding=self.holding, world_seq=self.world_seq,
                          rejected=self.bus.rejects.counts[self.command_key], sim_time=w.time)

    def publish_state(self) -> None:
        self.pub_state.put(self._state_msg())

    def _apply(self, cmd: JointCommand | SimReset) -> bool:
        if isinstance(cmd, SimReset):
            self._reset(cmd)
            return False
        try:
            gated = self.gate.admit(cmd.robot, cmd.session, cmd.q, cmd.seq, cmd.stamp_ns, self.world.target, cmd.sig)
        except CommandRejected as exc:
            self.bus.rejects.reject(self.command_key, str(exc), exc.reason)
            return False
        if gated.repeat:
            return False
        self.world.set_target(gated.target)
        self.applied_seq = cmd.seq
        self.clamped = gated.clamped
        self.holding = False
        self.settled = False
        return True

    def _is_settled(self) -> bool:
        w = self.world
        return bool(np.max(np.abs(w.q - w.target)) < SETTLE_TOL and np.max(np.abs(w.qd)) < SETTLE_VEL)

    # -- loops -----------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        self.bus.declare_alive(self.id)
        self.bus.add_queue("commands", self.commands.qsize)
        self.bus.publish_health(self.id)
        self.publish_world()
        self.publish_state()
        log.info("robot %s (%s, %d joints) in %s%s, %s clock", self.id, self.world.robot.name, self.world.dof,
                 self.s.task, f" / {self.s.variation}" if self.s.variation else "", self.s.clock)
        if self.s.clock == "lockstep":
            self._lockstep(stop)
        else:
            self._realtime(stop)

    def _lockstep(self, stop: threading.Event) -> None:
        last_beat = time.monotonic()
        while not stop.is_set():
            try:
                cmd = self.commands.get(timeout=0.1)
            except queue.Empty:
                if time.monotonic() - last_beat > 0.5:  # heartbeat, so late joiners (cameras too) see the state
                    self.publish_world()
                    self.publish_state()
                    last_beat = time.monotonic()
                continue
            if isinstance(cmd, SimReset):
                self._reset(cmd)
            elif self._apply(cmd):
                self.world.settle(self.s.settle_timeout_s, SETTLE_TOL, SETTLE_VEL)
                self.settled = True
                self.settled_ns = now_ns()
                self.publish_world()
                self.publish_state()
            else:
                self.publish_state()
            last_beat = time.monotonic()

    def _realtime(self, stop: threading.Event) -> None:
        dt = self.world.model.opt.timestep
        t_sim0, t_wall0 = self.world.time, time.monotonic()
        next_state = next_world = 0.0
        while not stop.is_set():
            while True:
                try:
                    self._apply(self.commands.get_nowait())
                except queue.Empty:
                    break
            if not self.settled and not self.holding and self.gate.stale():
                self.world.set_target(self.world.q)  # watchdog: hold where we are
                self.holding = True
                log.warning("commands stale for %.2f s while moving: holding position", self.s.watchdog_s)
            behind = (time.monotonic() - t_wall0) - (self.world.time - t_sim0)
            if behind > 0:
                self.world.step(min(int(behind / dt) + 1, 2000))
            now = time.monotonic()
            changed = False
            if not self.settled and self._is_settled():
                self.settled, self.settled_ns, changed = True, now_ns(), True
            if changed or now >= next_world:
                self.publish_world()
                next_world = now + 1 / self.s.world_hz
            if changed or now >= next_state:
                self.publish_state()
                next_state = now + 1 / self.s.state_hz
            time.sleep(0.002)


def serve(settings: RobotSimSettings, bus_settings: BusSettings, stop: threading.Event) -> None:
    with Bus(bus_settings, service="robot") as bus:
        RobotSimNode(settings, bus).run(stop)
    log.info("robot-sim stopped")
