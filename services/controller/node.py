"""The controller on the bus: UVS over Zenoh, with hot swap of the robot.

(A little over 400 lines: the bus rig's waits, retries and peer tracking share one lock and one
view of the robot; the servo logic itself lives in servo.py and uvs.py.)

The servo runs in the main thread (services/controller/servo.py, the exact step protocol).
Zenoh callbacks only record what arrives: joint states, frame seqs (and images for the
engineered task function), liveliness and goals.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from schemas import (
    ControllerStatus,
    Frame,
    JointCommand,
    JointState,
    RewardPairQuery,
    RewardPairReply,
    RobotInfo,
    SchemaError,
    ServoGoal,
    ServoSummary,
    WorldState,
)
from schemas import keys as K
from schemas.signing import SessionKey
from services.bus import Bus, BusSettings, Publisher, QueryTimeout, RemoteError
from services.controller.config import ControllerSettings
from services.controller.engineered import EngineeredTaskFunction, load_goal_image, point_to_point_for
from services.controller.servo import (
    Capture,
    RobotDesc,
    RobotLost,
    ServoError,
    ServoResult,
    Settled,
    Truth,
    WarmStart,
    learned_task_function,
    run_servo,
)
from services.runtime import wait_until

log = logging.getLogger("eyehand.controller")
REPEAT_S = 0.25
RECAPTURES = 3  # a frame the reward service dropped is captured again at most this often per query


class FrameNotHeld(ServoError):
    """The reward service still lacked a frame of the pair after the captures that could help."""


def not_held(reply: RewardPairReply, cameras: list[str], a: Capture, b: Capture) -> str:
    """What a refusal says of the pair's frames (RewardPairReply.missing and .held): "late" when the
    frames it lacks are all of `b` and newer than any it holds of their camera (or it holds none
    yet): on their way; "dropped" when it holds newer ones; "lost_a" when it lacks a frame of `a`,
    which no capture brings back (the robot has moved since); "unclear" when it names no frame, or
    one the pair does not have (an older or foreign service, another failure): taken for dropped."""
    of_a: dict[str, set[int]] = {}
    of_b: dict[str, set[int]] = {}
    for cam, sa, sb in zip(cameras, a.seqs, b.seqs, strict=True):
        of_a.setdefault(cam, set()).add(sa)
        of_b.setdefault(cam, set()).add(sb)
    lacked = [(cam, seq) for cam, seqs in reply.missing.items() for seq in seqs]
    if not lacked or any(seq not in of_a.get(cam, set()) | of_b.get(cam, set()) for cam, seq in lacked):
        return "unclear"
    if a is not b and any(seq in of_a[cam] for cam, seq in lacked):
        return "lost_a"
    late = all(cam not in reply.held or seq > reply.held[cam].hi for cam, seq in lacked)
    return "late" if late else "dropped"


class BusRig:
    """The Rig protocol over Zenoh for one robot id."""

    def __init__(self, bus: Bus, settings: ControllerSettings, robot_id: str, alive: threading.Event, cmd: Publisher,
                 session: str, missing_peers: Callable[[], list[str]] = list):
        self.bus, self.s, self.id, self.alive, self.session = bus, settings, robot_id, alive, session
        self.missing_peers = missing_peers  # the cameras and reward service gone: a wait for them ends at once
        rig = bus.rig
        self.cond = threading.Condition()
        self.state: JointState | None = None
        self.frames: dict[str, Frame] = {}
        self.world: WorldState | None = None
        self.last_infer_ms: float | None = None
        self.last_to_goal: np.ndarray | None = None  # R(b -> goal) of the last reward query, if the models tell
        self.last_level_gap: np.ndarray | None = None  # goal level - potential(b) of it, unsquashed
        self.last_object_share: dict[str, float | None] = {}  # of the object's goal pixels b shows, per camera
        self.cmd = cmd  # one publisher per robot for the node's life: its seqs must keep growing
        self.desc = self._query_info()
        self._subs = [bus.subscribe(K.robot_state(rig, robot_id), JointState, self._on_state),
                      bus.subscribe(K.world_state(rig), WorldState, self._on_world)]
        self._subs += [bus.subscribe(K.camera_frame(rig, cam), Frame, self._on_frame) for cam in settings.cameras]
        self._wait(lambda: self.state is not None, 5.0, "first joint state")

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
            self.bus._decls.remove(sub)

    def _query_info(self) -> RobotDesc:
        info = self.bus.query(K.robot_info(self.bus.rig, self.id), None, RobotInfo, timeout=3.0)
        # While a move is under way its command is repeated well within the robot's watchdog (so the
        # robot keeps moving while we live), and at least every REPEAT_S: a command the robot refused
        # because another session still held it is taken up once that session has gone quiet.
        self.repeat_s = min(info.watchdog_s / 3, REPEAT_S) if info.watchdog_s > 0 else REPEAT_S
        return RobotDesc(robot=info.robot, joint_names=tuple(info.joint_names), lower=np.array(info.lower),
                         upper=np.array(info.upper), max_step=np.array(info.max_step), task_joints=tuple(info.task_joints))

    def _on_state(self, msg: JointState, _k: str) -> None:
        with self.cond:
            self.state = msg
            self.cond.notify_all()

    def _on_frame(self, msg: Frame, _k: str) -> None:
        with self.cond:
            self.frames[msg.camera] = msg
            self.cond.notify_all()

    def _on_world(self, msg: WorldState, _k: str) -> None:
        self.world = msg

    def _wait(self, pred, timeout: float, what: str, every: tuple[float, Callable[[], None]] | None = None) -> None:
        """Wait for `pred()` (woken by the callbacks' notify); `every=(period, fn)` calls fn each period meanwhile."""
        next_call = [time.monotonic() + every[0] if every else float("inf")]

        def check() -> None:
            if not self.alive.is_set():
                raise RobotLost(f"robot {self.id} went away while waiting for {what}")
            if gone := self.missing_peers():
                raise ServoError(f"{', '.join(gone)} went away while waiting for {what}")
            if time.monotonic() >= next_call[0]:
                every[1]()
                next_call[0] = time.monotonic() + every[0]

        with self.cond:
            if not wait_until(pred, timeout, check=check, sleep=self.cond.wait, step=0.05):
                raise ServoError(f"timed out after {timeout:.1f} s waiting for {what}")

    # -- Rig protocol ----------------------------------------------------------------------
    def robot(self) -> RobotDesc:
        return self.desc

    def q(self) -> np.ndarray:
        return np.array(self.state.q)

    def move(self, q_target: np.ndarray) -> Settled:
        if not self.alive.is_set():
            raise RobotLost(f"robot {self.id} is gone")
        t0 = self.state.sim_time
        sent = self.cmd.put(JointCommand(robot=self.id, session=self.session, q=[float(x) for x in q_target]))
        try:
            # A command someone else slipped in after ours shows as another applied seq: our next
            # repeat is newer and puts our target back.
            self._wait(lambda: self.state.session == self.session and self.state.applied_seq == sent.seq and self.state.settled,
                       self.s.move_timeout_s, f"command {sent.seq} to settle", every=(self.repeat_s, lambda: self.cmd.repeat(sent)))
        except RobotLost:
            raise  # a lost robot is held for, not an error (hot swap)
        except ServoError as exc:
            raise ServoError(f"{exc}: the robot obeys session {self.state.session or '(none)'}, this controller is "
                             f"{self.session}") from None
        return Settled(q=np.array(self.state.q), settle_s=max(self.state.sim_time - t0, 0.0))

    def capture(self, with_images: bool) -> Capture:
        st = self.state

        def shows_settled(f: Frame | None) -> bool:
            if f is None:
                return False
            return f.world_seq >= st.world_seq if f.world_seq >= 0 else f.capture_ns > st.settled_ns

        seen = {c: (f.seq, f.world_seq) for c, f in self.frames.items()}
        self._wait(lambda: all(shows_settled(self.frames.get(c)) for c in self.s.cameras), self.s.frame_timeout_s,
                   f"frames showing world state {st.world_seq} (cameras {self.s.cameras}; at the start of the wait "
                   f"(frame seq, world seq) {seen})")
        frames = [self.frames[c] for c in self.s.cameras]
        images = [np.array(f.image()) for f in frames] if with_images else None
        return Capture(seqs=[f.seq for f in frames], images=images)

    def wait_for_reward_frames(self) -> None:
        """A reward service (or camera) that has just appeared may have missed the newest frames (the
        subscription was still on its way): ask for the newest frame until the service holds it."""
        end = time.monotonic() + self.s.frame_timeout_s
        while True:
            c = self.capture(False)
            try:
                self.reward(c, c)
                return
            except FrameNotHeld:  # not held yet, or it still holds a restarted camera's old stream
                if time.monotonic() > end:
                    raise
            self._wait(lambda c=c: all(self.frames[cam].seq > seq for cam, seq in zip(self.s.cameras, c.seqs, strict=True)),
                       max(end - time.monotonic(), 0.1), "a frame the reward service holds")

    def reward(self, a: Capture, b: Capture) -> np.ndarray:
        """R(a -> b) from the reward service. Within the reward timeout it asks again when no reply
        comes (routes still forming) or the reply is `busy` (a full queue), and captures `b` again
        when the service never received its frame (`b` shows the robot as it still stands; `b` is
        updated in place, so the servo goes on with the frame scored): a frame dropped on the way
        (the service holds newer ones) at most RECAPTURES times; while the service holds only older
        frames (its frames stall: a frozen peer on the bus was seen to stall a link for seconds)
        for up to the frame timeout, as a capture waits for a camera. The reply's `missing` and `held`
        tell the two apart (`not_held`); a refusal that names no frame of the pair, or a reply that
        does not decode (an older or a hostile peer), is taken for a dropped frame."""
        end = time.monotonic() + self.s.reward_timeout_s
        stall_end = time.monotonic() + self.s.frame_timeout_s
        busy = recaptured = behind = 0
        while True:
            q = RewardPairQuery(cameras=self.s.cameras, seq_a=a.seqs, seq_b=b.seqs)
            try:
                reply = self.bus.query(K.reward_pair(self.bus.rig), q, RewardPairReply, timeout=max(end - time.monotonic(), 0.1))
                kind = "ok" if reply.ok else not_held(reply, self.s.cameras, a, b)
                error = reply.error
            except QueryTimeout as exc:
                # No reply at once: the routes to a service that has just (re)appeared may still be
                # forming. Ask again while it is alive and time is left.
                if self.missing_peers() or time.monotonic() >= end:
                    raise ServoError(f"reward service: {exc}") from exc
                time.sleep(0.05)
                continue
            except RemoteError as exc:
                if "busy" not in str(exc) or self.missing_peers() or time.monotonic() >= end:
                    raise ServoError(f"reward service: {exc}" + (f" (after {busy} busy replies)" if busy else "")) from exc
                busy += 1
                if busy == 1:
                    log.warning("reward service busy, asking again within the reward timeout: %s", exc)
                time.sleep(min(0.01 * busy, 0.1))
                continue
            except SchemaError as exc:  # a reply this build cannot read
                kind, error = "unreadable", f"unreadable reply: {exc}"
            if kind in ("ok", "lost_a"):
                break
            now = time.monotonic()
            late = kind == "late"
            if late:
                if now >= stall_end:
                    break
                behind += 1
                if behind == 1:
                    log.warning("reward service holds no frame as new as R(%s -> %s) (%s): waiting up to %.0f s for "
                                "its frames", a.seqs, b.seqs, error, stall_end - now)
                end = min(stall_end, now + self.s.reward_timeout_s)  # a full reward timeout once its frames come
            else:
                if recaptured >= RECAPTURES or now >= end:
                    break
                recaptured += 1
                if kind == "dropped":
                    log.warning("reward service never received a frame of R(%s -> %s) (%s): capturing again (%d of %d)",
                                a.seqs, b.seqs, error, recaptured, RECAPTURES)
                else:
                    log.warning("reward service refused R(%s -> %s) with %s (%s): taken for a dropped frame, capturing "
                                "again (%d of %d)", a.seqs, b.seqs, "no frame of the pair named as missing"
                                if kind == "unclear" else "a reply that does not decode", error, recaptured, RECAPTURES)
            self._recapture(b, stall_end if late else end)
        if behind:
            log.info("reward service %s after %d captures it did not hold yet", "answered" if kind == "ok" else "still behind",
                     behind)
        if busy:
            log.info("reward service answered after %d busy replies", busy)
        if kind != "ok":
            failed = FrameNotHeld if kind in ("late", "dropped", "lost_a") else ServoError
            raise failed(f"reward service refused R({a.seqs} -> {b.seqs}): {error}")
        for name, got in (("goal gaps", reply.to_goal), ("goal level gaps", reply.level_gap)):
            if got and len(got) != len(reply.r):
                raise ServoError(f"reward service sent {len(got)} {name} for {len(reply.r)} rewards")
        self.last_infer_ms = reply.infer_ms
        self.last_to_goal = np.array(reply.to_goal) if reply.to_goal else None
        self.last_level_gap = np.array(reply.level_gap) if reply.level_gap else None
        self.last_object_share = {cam: reply.object_share.get(cam) for cam in self.s.cameras}
        return np.array(reply.r)

    def _recapture(self, b: Capture, end: float) -> None:
        """Capture `b` again from frames newer than its own (the robot has not moved since)."""
        old = list(b.seqs)
        self._wait(lambda: all(self.frames[cam].seq > seq for cam, seq in zip(self.s.cameras, old, strict=True)),
                   max(end - time.monotonic(), 0.1), f"frames newer than {old} (the reward service missed one)")
        c = self.capture(b.images is not None)
        b.seqs, b.images = c.seqs, c.images

    def truth(self) -> Truth | None:
        w = self.world  # ground truth, for reporting only (a real rig has none); never used for control
        if w is None or w.pixel_error is None:
            return None
        return Truth(pixel_error=w.pixel_error, error_3d_m=w.error_3d_m)


class ControllerNode:
    def __init__(self, settings: ControllerSettings, bus: Bus):
        self.s, self.bus = settings, bus
        rig = bus.rig
        self.status_pub = bus.publisher(K.controller_status(rig))
        self.robots: dict[str, bool] = {}
        self.robots_changed = threading.Condition()
        self.alive = {}  # robot id -> Event
        self.goal = "start" if settings.autostart else "hold"
        self.results: list[ServoResult] = []
        # The paper's J0 is per task, not per run: the next run on the same robot starts from the
        # last one's (run_servo checks it by one move and uses it only for the same joints and views).
        self.warm_starts: dict[str, WarmStart] = {}
        self.cmd_pubs: dict[str, Publisher] = {}
        # This run of the controller: its session id is a public key and every command it sends is
        # signed, so a peer that reads the id off the bus cannot command under it (docs/safety.md).
        self.key = SessionKey()
        self.session = self.key.session
        bus.watch_alive(K.alive_of(rig, "robot"), self._on_robot)
        # What a servo needs besides the robot: its cameras and, for the learned task function, a
        # reward service. It starts only once their liveliness tokens are there, and stops when one goes.
        self.peers: dict[str, bool] = {}
        bus.watch_alive(K.alive_of(rig, "camera"), self._on_peer)
        if settings.task_function == "learned":
            bus.watch_alive(K.alive_of(rig, "reward"), self._on_peer)
        bus.subscribe(K.controller_goal(rig), ServoGoal, self._on_goal)
        bus.queryable(K.controller_goal(rig), ServoGoal, self._on_goal_query)

    def _on_robot(self, key: str, alive: bool) -> None:
        rid = key.rsplit("/", 1)[-1]
        with self.robots_changed:
            self.robots[rid] = alive
            self.alive.setdefault(rid, threading.Event())
            (self.alive[rid].set if alive else self.alive[rid].clear)()
            self.robots_changed.notify_all()
        log.info("robot %s %s", rid, "appeared" if alive else "went away")

    def _on_peer(self, key: str, alive: bool) -> None:
        with self.robots_changed:
            self.peers[key] = alive
            self.robots_changed.notify_all()

    def _ask_peers(self) -> None:
        """Ask for the peers' tokens rather than rely on change events alone (seen once: resumed after a
        SIGSTOP, the controller lost a camera's token and waited on for a camera that was running)."""
        rig = self.bus.rig
        up = set(self.bus.alive_now(K.alive_all(rig), timeout=0.5))
        prefixes = [K.alive_of(rig, "camera").removesuffix("*"), K.alive_of(rig, "reward").removesuffix("*")]
        with self.robots_changed:
            for key in up | set(self.peers):
                if any(key.startswith(p) for p in prefixes):
                    self.peers[key] = key in up

    def missing_peers(self) -> list[str]:
        """The cameras and reward service the servo needs whose liveliness is not there."""
        rig = self.bus.rig
        with self.robots_changed:
            up = {k for k, a in self.peers.items() if a}
        missing = [f"camera {c}" for c in self.s.cameras if K.alive(rig, "camera", c) not in up]
        reward = K.alive_of(rig, "reward").removesuffix("*")
        if self.s.task_function == "learned" and not any(k.startswith(reward) for k in up):
            missing.append("the reward service")
        return missing

    def _on_goal(self, goal: ServoGoal, _k: str) -> None:
        self.goal = goal.action
        if goal.max_steps:
            self.s = self.s.model_copy(update={"uvs": self.s.uvs.model_copy(update={"max_steps": goal.max_steps})})
        with self.robots_changed:
            self.robots_changed.notify_all()

    def _on_goal_query(self, goal: ServoGoal) -> ControllerStatus:
        self._on_goal(goal, "")
        return ControllerStatus(phase="idle", message=f"goal {goal.action} accepted")

    def publish(self, phase: str, robot: str = "", message: str = "", status: dict | None = None, stop_reason: str = "",
                truth: Truth | None = None, summary: ServoSummary | None = None) -> None:
        st = status or {}
        self.status_pub.put(ControllerStatus(
            phase=phase, robot=robot, task_function=self.s.task_function, step=st.get("step", 0),
            j0_moves=st.get("j0_moves", 0), j0_time_s=st.get("j0_time_s", 0.0), reestimates=st.get("reestimates", 0),
            J=st.get("J", []), last_reward=st.get("last_reward") or [], dq=st.get("dq") or [],
            stop_reason=stop_reason or (st.get("stop_reason") or ""), message=message[:8000],
            accumulated_reward=float(st.get("accumulated_reward", 0.0)), goal_gap=st.get("goal_gap") or [],
            pixel_error=None if truth is None else truth.pixel_error, error_3d_m=None if truth is None else truth.error_3d_m,
            summary=summary))

    def _pick_robot(self) -> str | None:
        with self.robots_changed:
            live = [r for r, a in self.robots.items() if a]
        if self.s.robot is not None:
            return self.s.robot if self.s.robot in live else None
        return live[0] if live else None

    def task_function(self):
        if self.s.task_function == "learned":
            return learned_task_function(self.s.learned_signal, level_tolerance=self.s.level_tolerance,
                                         level_optimum=self.s.level_optimum)
        p2p = point_to_point_for(self.s.object_rgb, self.s.target_rgb)
        offsets = None
        if self.s.goal_images:
            if len(self.s.goal_images) != len(self.s.cameras):
                raise ServoError(f"{len(self.s.goal_images)} goal images for {len(self.s.cameras)} cameras: give one per camera")
            offsets = EngineeredTaskFunction.offsets_from_goal_images(p2p, [load_goal_image(p) for p in self.s.goal_images])
        return EngineeredTaskFunction(p2p, offsets)

    def run(self, stop: threading.Event) -> int:
        """Servo until stopped; with `once`, the exit code says how the one run ended (1: error)."""
        self.bus.declare_alive("controller")
        self.bus.publish_health("controller")
        log.info("controller session %s", self.session)
        self.publish("waiting_robot", message="waiting for a robot")
        said = None
        while not stop.is_set():
            rid = self._pick_robot()
            missing = self.missing_peers() if rid is not None and self.goal == "start" else []
            if missing:
                self._ask_peers()
                missing = self.missing_peers()
            if missing and missing != said:
                log.info("waiting for %s", ", ".join(missing))
                self.publish("waiting_peers", robot=rid, message=f"waiting for {', '.join(missing)}")
            said = missing or None
            if rid is None or self.goal != "start" or missing:
                with self.robots_changed:
                    self.robots_changed.wait(0.2)
                continue
            try:
                self._servo(rid, stop)
            except RobotLost as exc:
                log.warning("%s: holding until a robot is back", exc)
                self.publish("holding", robot=rid, message=str(exc), stop_reason="robot_lost")
                continue
            except ServoError as exc:
                if self.missing_peers():  # it failed because a peer went: start over once it is back
                    log.warning("%s: %s went away; servo starts over when it is back", exc, ", ".join(self.missing_peers()))
                    continue
                log.error("servo failed: %s", exc)
                self.publish("error", robot=rid, message=str(exc))
                if self.s.once:
                    return 1
                self.goal = "hold"
                continue
            except Exception as exc:  # noqa: BLE001 - a bug in one run must not take the controller down
                log.exception("servo failed unexpectedly")
                self.publish("error", robot=rid, message=f"{type(exc).__name__}: {exc}")
                if self.s.once:
                    return 1
                self.goal = "hold"
                continue
            if self.s.once:
                return 0
            self.goal = "hold"
        return 0

    def _servo(self, rid: str, stop: threading.Event) -> None:
        alive = self.alive[rid]
        task_function = self.task_function()
        if rid not in self.cmd_pubs:
            self.cmd_pubs[rid] = self.bus.publisher(K.robot_command(self.bus.rig, rid), seal=self.key.sign)
        rig = BusRig(self.bus, self.s, rid, alive, self.cmd_pubs[rid], self.session, self.missing_peers)
        try:
            log.info("servoing robot %s (%d task joints) with the %s task function", rid, len(rig.desc.task_index), self.s.task_function)
            if self.s.task_function == "learned":
                rig.wait_for_reward_frames()
            self.publish("estimating", robot=rid)

            def on_move(uvs, rec) -> None:
                # "done" is published once, with the summary, after the run
                phase = "servoing" if uvs.phase == "done" else uvs.phase
                self.publish(phase, robot=rid, status=uvs.status(), truth=rig.truth())

            result = run_servo(rig, task_function, self.s.uvs,
                               should_stop=lambda: (stop.is_set() or self.goal != "start" or not alive.is_set()
                                                    or bool(self.missing_peers())),
                               on_move=on_move, warm_start=self.warm_starts.get(rid))
            if not alive.is_set():
                raise RobotLost(f"robot {rid} went away mid-servo")
            if self.missing_peers():
                raise ServoError(f"{', '.join(self.missing_peers())} went away mid-servo")
            self.results.append(result)
            if result.warm_start is not None:
                self.warm_starts[rid] = result.warm_start
            summary = result.summary()
            log.info("servo done: %s", summary.model_dump_json())
            self.publish("done", robot=rid, stop_reason=result.stop_reason, truth=result.end, summary=summary,
                         message=f"{result.stop_reason} after {result.steps} steps ({result.moves} moves)")
        finally:
            rig.close()


def serve(settings: ControllerSettings, bus_settings: BusSettings, stop: threading.Event) -> int:
    with Bus(bus_settings, service="controller") as bus:
        code = ControllerNode(settings, bus).run(stop)
    log.info("controller stopped")
    return code
