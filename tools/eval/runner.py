"""The trial harness: seeded trials through the real services, one set of OS processes per row.

`eyehand eval`, `eyehand demo` and `eyehand bench loop` all run their trials here.

Per row: robot-sim (lockstep clock), one sim camera per view (a frame for every world state), the
reward service (learned rows) and the controller waiting for a start goal, all on a private
loopback bus (own port and rig name, so two rows run side by side with `--jobs 2`). Per trial:
`robot/<id>/reset` with the trial's seed puts the robot at the seeded start, a `start` goal runs
one servo, and the controller's final `done` status carries its summary. Ground truth comes from
the simulator's world state (exact pixel error in the 580x580 main image and 3D error), never
from the controller's view; it is used for scoring only (schemas.tasks.judge). A trial waits for
the frame and world state of its reset (world seq), sends its goal by query (so the controller has
taken it), and ends on the controller's summary, an error, `holding` (robot lost) or its timeout.
"""

from __future__ import annotations

import hashlib
import json
import logging
import queue
import shutil
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from schemas import ControllerStatus, Frame, JointState, ServoGoal, ServoSummary, SimReset, WorldState
from schemas import keys as K
from schemas.tasks import judge
from services.bus import Bus, BusError, BusSettings, QueryTimeout, RemoteError, free_loopback_port
from services.runtime import wait_until
from tools.eval.plan import Plan, RowSpec
from tools.processes import Processes
from tools.provenance import code_hash, digest

log = logging.getLogger("eyehand.eval")


class EvalError(RuntimeError):
    """A row's services did not come up or stopped answering (their logs say why)."""


@dataclass
class TrialResult:
    row: str
    trial: int
    seed: int
    stop_reason: str
    ok: bool  # the servo ran to a normal end (not an error or a timeout)
    success_px: bool = False
    success_3d: bool = False
    success_3d_2cm: bool = False
    pixel_error: float | None = None
    error_3d_m: float | None = None
    start_pixel_error: float | None = None
    start_error_3d_m: float | None = None
    steps: int = 0
    moves: int = 0
    j0_moves: int = 0
    j0_time_s: float = 0.0
    probe_kinds: dict[str, int] = field(default_factory=dict)  # probe moves by purpose (j0, reprobe, check, ...)
    fallback_after: int | None = None  # servo steps after which the reward took over from the stalled potential
    reestimates: int = 0
    wall_s: float = 0.0
    message: str = ""
    curve: list[dict] = field(default_factory=list)  # per move: phase, mean reward, accumulated, errors
    frames: dict[str, str] = field(default_factory=dict)  # "start"/"end" -> image path (examples only)
    summary: ServoSummary | None = None
    """The controller's own summary of a normal end (per-section timings, ...): for `bench loop`,
    not written to results.json (the fields above are what a report shows)."""

    def to_json(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k != "summary"}



def _camera_hides(model: Path) -> list[str]:
    """The sim camera's flags for the frames a task function was trained on (carrier or scene hidden)."""
    from services.reward.model import read_metadata

    if not Path(model).exists():
        return []  # the reward service names the missing file when it starts
    pre = read_metadata(model).get("input", {})
    return ["--hide-scene"] if pre.get("scene_hidden") else ["--hide-carrier"] if pre.get("carrier_hidden") else []


def service_commands(row: RowSpec, models: dict[str, Path], seed: int, goal_images: list[Path] = (),
                     clock: str = "lockstep") -> dict[str, list[str]]:
    """The `eyehand run` argument lists of a row's services (camera name -> model path in `models`;
    engineered: one goal image or video per camera). Lockstep renders every world state; the
    realtime clock (latency benchmarks) runs physics at wall speed and the cameras at 30 fps."""
    # the harness resets the robot to each trial's seeded start: robot-sim refuses resets unless told
    robot = ["robot-sim", "--robot", row.robot, "--task", row.task, "--seed", str(seed), "--clock", clock, "--allow-reset"]
    if row.variation:
        robot += ["--variation", row.variation]
    cmds = {"robot-sim": robot}
    for cam in row.cameras:
        cmds[f"camera-{cam}"] = ["camera", "--source", "sim", "--camera", cam, "--fps", "0" if clock == "lockstep" else "30"]
        if row.controller == "learned":
            cmds[f"camera-{cam}"] += _camera_hides(models[cam])  # the frames the model learned from
    cam_args = [a for c in row.cameras for a in ("--camera", c)]
    if row.controller == "learned":
        cmds["reward"] = ["reward", *[a for c in row.cameras for a in ("--model", f"{c}={models[c]}")], *cam_args,
                          "--device", "cpu"]
    cmds["controller"] = ["controller", "--robot", row.robot, "--task-function", row.controller, "--task", row.task,
                          *cam_args, "--step", row.step, "--max-steps", str(row.max_steps), "--no-autostart"]
    if row.controller == "engineered":
        cmds["controller"] += [a for g in goal_images for a in ("--goal-image", str(g))]
    if row.refine is not None:
        cmds["controller"] += ["--refine", "on" if row.refine else "off"]
    cmds["controller"] += list(row.servo_args)
    return cmds


class RowRig:
    """A row's services plus the harness's own bus session: `trial(seed)` runs one seeded servo."""

    def __init__(self, row: RowSpec, models: dict[str, Path], log_dir: Path, seed: int = 0,
                 port: int | None = None, rig: str | None = None, ready_timeout_s: float = 120.0,
                 goal_images: list[Path] = (), clock: str = "lockstep"):
        self.row, self.goal_images, self.clock = row, list(goal_images), clock
        self.port = port or free_loopback_port()
        self.rig = rig or f"eval{self.port}"
        self.services = Processes(log_dir, port=self.port, rig=self.rig, forked=True, OMP_NUM_THREADS="1")
        self.models, self.seed, self.ready_timeout_s = models, seed, ready_timeout_s
        self.cond = threading.Condition()
        self.world: WorldState | None = None
        self.frame: Frame | None = None
        self.statuses: list[ControllerStatus] = []
        self.points: list[dict] = []
        self.bus: Bus | None = None

    def __enter__(self) -> RowRig:
        try:
            for name, args in service_commands(self.row, self.models, self.seed, self.goal_images, self.clock).items():
                self.services.start(name, "run", *args)
            self.bus = Bus(BusSettings.loopback(self.port, self.rig), service="eval")
            rig = self.rig
            self.bus.subscribe(K.world_state(rig), WorldState, self._on_world)
            self.bus.subscribe(K.camera_frame(rig, self.row.cameras[0]), Frame, self._on_frame)
            self.bus.subscribe(K.controller_status(rig), ControllerStatus, self._on_status)
            self._wait_ready()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        self.services.stop()

    # -- callbacks -------------------------------------------------------------------------
    def _on_world(self, msg: WorldState, _k: str) -> None:
        with self.cond:
            self.world = msg
            self.cond.notify_all()

    def _on_frame(self, msg: Frame, _k: str) -> None:
        with self.cond:
            self.frame = msg
            self.cond.notify_all()

    def _on_status(self, msg: ControllerStatus, _k: str) -> None:
        with self.cond:
            self.statuses.append(msg)
            if msg.last_reward and not _final(msg):  # one status per move
                w = self.world  # published before the move's frames, so already here: the move's end state
                px = msg.pixel_error if msg.pixel_error is not None else (None if w is None else w.pixel_error)
                e3 = msg.error_3d_m if msg.error_3d_m is not None else (None if w is None else w.error_3d_m)
                self.points.append({"move": len(self.points) + 1, "phase": msg.phase, "step": msg.step,
                                    "reward": float(np.mean(msg.last_reward)),
                                    "accumulated_reward": msg.accumulated_reward, "pixel_error": px, "error_3d_m": e3})
            self.cond.notify_all()

    # -- waiting ---------------------------------------------------------------------------
    def _check_alive(self, what: str) -> None:
        dead = self.services.dead()
        if dead:
            raise EvalError(f"service {dead[0]} exited while waiting for {what}:\n{self.services.tail(dead[0])}")

    def _wait(self, pred: Callable[[], bool], timeout: float, what: str) -> None:
        with self.cond:  # the callbacks notify, so the wait wakes on each message
            if not wait_until(pred, timeout, check=lambda: self._check_alive(what), sleep=self.cond.wait, step=0.1):
                raise EvalError(f"timed out after {timeout:.0f} s waiting for {what} (logs: {self.services.log_dir})")

    def _wait_ready(self) -> None:
        want = {K.alive(self.rig, "robot", self.row.robot), K.alive(self.rig, "controller", "controller")}
        want |= {K.alive(self.rig, "camera", c) for c in self.row.cameras}
        if self.row.controller == "learned":
            want.add(K.alive(self.rig, "reward", "reward"))
        missing = set(want)

        def up() -> bool:
            missing.clear()
            missing.update(want - set(self.bus.alive_now(K.alive_all(self.rig), timeout=0.5)))
            return not missing

        if not wait_until(up, self.ready_timeout_s, check=lambda: self._check_alive("the services to start"), step=0.2):
            raise EvalError(f"services not up after {self.ready_timeout_s:.0f} s: missing {sorted(missing)} "
                            f"(logs: {self.services.log_dir})")
        self._wait(lambda: self.frame is not None and self.world is not None, 30.0, "first frame and world state")

    # -- one trial -------------------------------------------------------------------------
    def trial(self, index: int, seed: int, timeout_s: float = 600.0) -> tuple[TrialResult, np.ndarray | None, np.ndarray | None]:
        """Reset to `seed`, servo once; the result plus the main camera's start and end images."""
        assert self.bus is not None
        state = self.bus.query(K.robot_reset(self.rig, self.row.robot), SimReset(seed=seed), JointState, timeout=15.0)
        self._wait(lambda: self.frame is not None and self.frame.world_seq >= state.world_seq
                   and self.world is not None and self.world.seq >= state.world_seq, 30.0, f"the start frame of seed {seed}")
        with self.cond:
            start_img = np.array(self.frame.image())
            start_world = self.world
            self.statuses.clear()
            self.points = []
        t0 = time.perf_counter()
        self._goal("start")
        final: list[ControllerStatus] = []

        def finished() -> bool:
            final[:] = [s for s in self.statuses if _final(s)]
            return bool(final)

        try:
            self._wait(finished, timeout_s, f"the end of trial {index} (seed {seed})")
            end = final[0]
        except EvalError as exc:
            if "timed out" not in str(exc):
                raise
            self._goal("stop")  # the servo stops at its next move and reports done
            try:
                self._wait(finished, 60.0, "the controller to stop")
                end = final[0]
            except EvalError:
                end = ControllerStatus(phase="error", message="controller did not stop")
            end = end.model_copy(update={"phase": "error", "stop_reason": "timeout",
                                         "message": f"trial ran over {timeout_s:.0f} s; {end.message}"[:2000]})
        wall = time.perf_counter() - t0
        # The end image shows the state the controller finished in (its last settled move).
        with self.cond:
            world = self.world
            end_img = np.array(self.frame.image()) if self.frame is not None else None
            points = list(self.points)
        res = TrialResult(row=self.row.key(), trial=index, seed=seed, stop_reason=end.stop_reason or end.phase,
                          ok=end.phase == "done", start_pixel_error=start_world.pixel_error,
                          start_error_3d_m=start_world.error_3d_m, wall_s=wall, curve=points)
        if end.phase == "done":
            s = res.summary = end.summary
            res.steps, res.moves = s.steps, s.moves
            res.j0_moves, res.j0_time_s, res.reestimates = s.j0_moves, s.j0_time_s, s.reestimates
            res.probe_kinds, res.fallback_after = dict(s.probe_kinds), s.fallback_after
        else:
            res.message = end.message
            res.steps, res.moves = end.step, len(points)
            res.j0_moves, res.j0_time_s, res.reestimates = end.j0_moves, end.j0_time_s, end.reestimates
        # Scored on the simulator's world state after the last move, not on the controller's report.
        res.pixel_error, res.error_3d_m = world.pixel_error, world.error_3d_m
        for k, v in judge(res.pixel_error, res.error_3d_m).items():
            setattr(res, k, v)
        return res, start_img, end_img

    def _goal(self, action: str) -> None:
        try:
            self.bus.query(K.controller_goal(self.rig), ServoGoal(action=action), ControllerStatus, timeout=10.0)
        except (QueryTimeout, RemoteError) as exc:
            raise EvalError(f"controller did not take the {action} goal: {exc}\n{self.services.tail('controller')}") from exc


def _final(s: ControllerStatus) -> bool:
    """The status that ends a servo run: the summary `done`, an `error`, or `holding` (robot lost)."""
    return (s.phase == "done" and s.summary is not None) or s.phase in ("error", "holding")


def save_thumbnail(img: np.ndarray, path: Path, side: int = 200) -> str:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    small = cv2.resize(img, (side, side), interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(path), cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 80])
    return str(path)


ROW_RESTARTS = 1
"""A row whose services fail mid-row is started afresh this many times (each failure costs one trial)."""


def run_row(row: RowSpec, models: dict[str, Path], seeds: list[int], log_dir: Path, frames_dir: Path | None,
            on_trial: Callable[[TrialResult], None] = lambda r: None, trial_timeout_s: float = 600.0,
            goal_images: list[Path] = ()) -> list[TrialResult]:
    """All trials of one row in one set of services; thumbnails of the first success and failure.

    A service that fails (a crash, no reply) costs the trial it failed in, recorded as a service_error
    with what went wrong; the row's services then start afresh for the trials left (each start's logs
    in their own folder), and after ROW_RESTARTS such restarts the rest are recorded as errors too.
    Never an exception: one row's failure does not end the other rows."""
    results: list[TrialResult] = []
    examples: set[bool] = set()
    todo = list(enumerate(seeds))

    def failed(i: int, seed: int, exc: BaseException) -> None:
        res = TrialResult(row=row.key(), trial=i, seed=seed, stop_reason="service_error", ok=False,
                          message=f"{type(exc).__name__}: {exc}"[:2000])
        results.append(res)
        on_trial(res)

    for start in range(ROW_RESTARTS + 1):
        logs = log_dir if start == 0 else log_dir / f"restart{start}"
        try:
            with RowRig(row, models, logs, seed=seeds[0], goal_images=goal_images) as rr:
                while todo:
                    i, seed = todo.pop(0)
                    try:
                        res, a, b = rr.trial(i, seed, trial_timeout_s)
                    except (EvalError, BusError) as exc:  # this trial is lost; the services start afresh
                        log.error("row %s, trial %d: %s", row.label(), i, exc)
                        failed(i, seed, exc)
                        break
                    if frames_dir is not None and res.success_px not in examples and a is not None and b is not None:
                        examples.add(res.success_px)
                        stem = f"{row.key()}_t{i}"
                        res.frames = {"start": save_thumbnail(a, frames_dir / f"{stem}_start.jpg"),
                                      "end": save_thumbnail(b, frames_dir / f"{stem}_end.jpg")}
                    results.append(res)
                    on_trial(res)
        except (EvalError, BusError) as exc:  # the services did not come up
            log.error("row %s: %s", row.label(), exc)
            while todo:
                failed(*todo.pop(0), exc)
        if not todo:
            break
    while todo:  # out of restarts
        failed(*todo.pop(0), EvalError(f"the row's services failed {ROW_RESTARTS + 1} times (logs: {log_dir})"))
    return results


# The code a row's trials run: the services and their CLI, and this harness. A change there must not
# be answered from rows an earlier run finished (nor a retrained model: RowCache keys on the files).
TRIAL_CODE = ("services", "schemas", "tools/eval/runner.py", "tools/processes.py", "tools/run.py", "tools/cli.py")


class RowCache:
    """Finished rows by what decides their trials (the row, its models, the seeds, the trial timeout,
    the code), so an interrupted evaluation goes on where it stopped. Only rows whose services all ran
    are kept: a row with a service error is run again."""

    def __init__(self, root: Path, seeds: list[int], trial_timeout_s: float, model_paths: dict[str, Path] | None = None):
        self.root, self.seeds, self.timeout = root, list(seeds), trial_timeout_s
        self.model_paths = dict(model_paths or {})
        self._file_digests: dict[Path, str] = {}
        self.reused: list[str] = []
        """Keys of the rows taken from the cache in this run."""

    def _model_digest(self, key: str) -> str | None:
        """The model file's content hash: a model spec's key names what it was trained from and how,
        not the training code, so a retrained model (a changed default, say) gets rows of its own."""
        path = self.model_paths.get(key)
        if path is None:
            return None
        if path not in self._file_digests:
            self._file_digests[path] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
        return self._file_digests[path]

    def folder(self, row: RowSpec) -> Path:
        ident = {"row": row.model_dump(mode="json"), "models": [[m.key(), self._model_digest(m.key())] for m in row.models],
                 "seeds": self.seeds, "timeout": self.timeout, "code": code_hash(TRIAL_CODE)}
        return self.root / f"{row.key()}-{digest(ident, 12)}"

    def load(self, row: RowSpec, frames_dir: Path | None) -> list[TrialResult] | None:
        """The row's trials from an earlier run (their thumbnails copied into frames_dir), or None."""
        path = self.folder(row) / "trials.json"
        try:
            trials = [TrialResult(**t) for t in json.loads(path.read_text())]
        except (OSError, ValueError, TypeError):
            return None
        for t in trials:
            for k, name in list(t.frames.items()):
                if frames_dir is None:
                    t.frames.pop(k)
                    continue
                frames_dir.mkdir(parents=True, exist_ok=True)
                t.frames[k] = shutil.copy(path.parent / name, frames_dir / name)
        self.reused.append(row.key())
        return trials

    def save(self, row: RowSpec, trials: list[TrialResult]) -> None:
        if any(t.stop_reason == "service_error" for t in trials):
            return
        folder = self.folder(row)
        folder.mkdir(parents=True, exist_ok=True)
        out = []
        for t in trials:
            d = t.to_json()
            for k, p in d["frames"].items():
                d["frames"][k] = Path(shutil.copy(p, folder / Path(p).name)).name
            out.append(d)
        tmp = folder / "trials.json.tmp"
        tmp.write_text(json.dumps(out))
        tmp.replace(folder / "trials.json")  # whole or not at all


def run_plan(plan: Plan, model_paths: dict[str, Path], log_dir: Path, frames_dir: Path | None, jobs: int = 1,
             progress: bool = True, trial_timeout_s: float = 600.0,
             goal_images: Callable[[RowSpec], list[Path]] = lambda r: [],
             row_cache: RowCache | None = None) -> list[TrialResult]:
    """Every row's trials, `jobs` rows at a time (each its own services and bus); with `row_cache`, rows
    an earlier run of the same code finished are taken from it (its ``reused`` names them)."""
    from tqdm import tqdm

    todo: queue.Queue[RowSpec] = queue.Queue()
    # Learned rows start first: they are the long ones, so the two workers end close together.
    for r in sorted(plan.rows.values(), key=lambda r: r.controller != "learned"):
        todo.put(r)
    results: list[TrialResult] = []
    lock = threading.Lock()
    bar = tqdm(total=len(plan.rows) * len(plan.seeds), desc="trials", unit="trial", disable=not progress, file=sys.stderr)
    ok = {"px": 0, "3d": 0}

    def on_trial(res: TrialResult) -> None:
        with lock:
            results.append(res)
            ok["px"] += res.success_px
            ok["3d"] += res.success_3d
            bar.set_postfix(px=ok["px"], cm1=ok["3d"])
            bar.update()

    errors: list[BaseException] = []

    def worker() -> None:
        while True:
            try:
                row = todo.get_nowait()
            except queue.Empty:
                return
            try:
                done = row_cache.load(row, frames_dir) if row_cache is not None else None
                if done is not None:
                    for res in done:
                        on_trial(res)
                    continue
                models = {m.camera: model_paths[m.key()] for m in row.models}
                trials = run_row(row, models, plan.seeds, log_dir / row.key(), frames_dir, on_trial, trial_timeout_s,
                                 goal_images(row))
                if row_cache is not None:
                    row_cache.save(row, trials)
            except BaseException as exc:  # noqa: BLE001 - surfaced after the other worker finishes
                errors.append(exc)
                return

    threads = [threading.Thread(target=worker, name=f"eval-{i}") for i in range(max(1, min(jobs, len(plan.rows))))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    bar.close()
    if errors:
        raise errors[0]
    return sorted(results, key=lambda r: (list(plan.rows).index(r.row), r.trial))
