"""Pydantic v2 models of every message on the eyehand bus.

Every model forbids extra fields, rejects NaN/inf and bounds its sizes, so that a decoded
message is safe to act on. The codec (``schemas.codec``) adds the schema version, ``seq`` and
``stamp_ns`` envelope fields, which every message carries.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

MAX_JOINTS = 32
MAX_REWARD_DIM = 64
MAX_STATE_VALUES = 8192
MAX_SIDE_PX = 4096
MAX_NAME = 64

Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME, pattern=r"^[A-Za-z0-9_\-.]+$")]
NameOrEmpty = Annotated[str, Field(max_length=MAX_NAME, pattern=r"^[A-Za-z0-9_\-.]*$")]
Text = Annotated[str, Field(max_length=2000)]
Joints = Annotated[list[float], Field(max_length=MAX_JOINTS)]
Vector = Annotated[list[float], Field(max_length=MAX_REWARD_DIM)]


class Message(BaseModel):
    """Envelope shared by every message: a per-publisher sequence number and a wall-clock stamp."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)

    seq: int = Field(0, ge=0, lt=2**63)
    stamp_ns: int = Field(0, ge=0, lt=2**63)


class FrameHeader(Message):
    """Everything of a Frame but its pixels (the codec validates this, then checks the buffer size)."""

    camera: Name
    width: int = Field(gt=0, le=MAX_SIDE_PX)
    height: int = Field(gt=0, le=MAX_SIDE_PX)
    channels: Literal[1, 3]
    encoding: Literal["rgb8", "mono8"]
    # The world-state seq the image shows (sim source); -1 for real cameras.
    world_seq: int = Field(-1, ge=-1)
    capture_ns: int = Field(0, ge=0)
    # The carrier (robot or hand) is painted gray (sim camera --hide-carrier): a model trained on
    # carrier-hidden demos needs such frames, and its reward service refuses others.
    carrier_hidden: bool = False
    # Everything but the task's object and target is painted gray (sim camera --hide-scene; the
    # carrier too, so carrier_hidden is set as well).
    scene_hidden: bool = False

    @model_validator(mode="after")
    def _scene_hides_carrier(self):
        if self.scene_hidden and not self.carrier_hidden:
            raise ValueError("scene_hidden frames hide their carrier too: carrier_hidden must be set as well")
        return self

    def expected_size(self) -> int:
        return self.width * self.height * self.channels

    def check_pixels(self, nbytes: int) -> None:
        if nbytes != self.expected_size():
            raise ValueError(
                f"pixel buffer has {nbytes} bytes, shape {self.height}x{self.width}x{self.channels} needs {self.expected_size()}"
            )
        if (self.channels == 3) != (self.encoding == "rgb8"):
            raise ValueError(f"encoding {self.encoding} does not match {self.channels} channels")


class Frame(FrameHeader):
    """One camera image, raw pixels row-major (H, W, C), uint8. `data` may be a memoryview (zero-copy decode)."""

    model_config = ConfigDict(arbitrary_types_allowed=True)
    data: bytes = Field(max_length=MAX_SIDE_PX * MAX_SIDE_PX * 3)

    @model_validator(mode="after")
    def _size_matches_shape(self) -> Frame:
        self.check_pixels(len(self.data))
        return self

    def image(self) -> np.ndarray:
        """The pixels as a read-only (H, W, C) uint8 array, without a copy."""
        return np.frombuffer(self.data, dtype=np.uint8).reshape(self.height, self.width, self.channels)


class JointCommand(Message):
    """Absolute joint targets for one robot; the robot clamps and reports what it applied.

    `session` names the sending controller's run of the process (a random id): the robot orders
    seqs per session and obeys one session at a time (docs/safety.md). Sending the same command
    again (same session, seq and q, a fresh stamp) renews the target's validity for the realtime
    watchdog without moving anything.

    A session named ``k.<public key>`` is signed (schemas/signing.py): `sig` is its key's signature
    of the command, and the robot refuses the command without it, so nobody who only reads the
    session id off the bus can command under it. Other sessions are unsigned and carry no `sig`.
    """

    robot: Name
    session: Name
    q: Joints = Field(min_length=1)
    sig: bytes = Field(b"", max_length=64)


class JointState(Message):
    """What the robot actually did: joint positions and the last command applied."""

    robot: Name
    names: list[Name] = Field(max_length=MAX_JOINTS)
    q: Joints
    target: Joints
    # seq of the last command applied (-1: none yet), the session it came from (the one the robot
    # obeys now; "" before the first command), and whether its motion has settled.
    applied_seq: int = Field(-1, ge=-1)
    session: NameOrEmpty = ""
    settled: bool = True
    settled_ns: int = Field(0, ge=0)
    clamped: bool = False
    holding: bool = False  # watchdog: commands went stale, position is held
    world_seq: int = Field(-1, ge=-1)
    rejected: int = Field(0, ge=0)  # messages refused on the command key (schema and gate; Health has the reasons)
    sim_time: float = 0.0

    @model_validator(mode="after")
    def _lengths(self) -> JointState:
        if not (len(self.names) == len(self.q) == len(self.target)):
            raise ValueError(f"names, q and target lengths differ: {len(self.names)}, {len(self.q)}, {len(self.target)}")
        return self


class RobotInfo(Message):
    """Answer of robot/<id>/info: what a controller needs to drive this robot."""

    robot: Name
    model: Text
    dof: int = Field(gt=0, le=MAX_JOINTS)
    joint_names: list[Name] = Field(max_length=MAX_JOINTS)
    lower: Joints
    upper: Joints
    max_step: Joints
    # Joints the current task uses (the others are held).
    task_joints: list[Name] = Field(default_factory=list, max_length=MAX_JOINTS)
    task: Text = ""
    task_dof: int = Field(0, ge=0, le=MAX_REWARD_DIM)
    # Realtime watchdog: a moving robot holds when no command or repeat came for this long (0: none,
    # lockstep). A controller repeats its command well within it while a move is under way.
    watchdog_s: float = Field(0.0, ge=0, le=60)

    @model_validator(mode="after")
    def _lengths(self) -> RobotInfo:
        n = self.dof
        for name in ("joint_names", "lower", "upper", "max_step"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} entries, dof is {n}")
        if any(lo > hi for lo, hi in zip(self.lower, self.upper, strict=True)):
            raise ValueError("lower limit above upper limit")
        unknown = set(self.task_joints) - set(self.joint_names)
        if unknown:
            raise ValueError(f"task joints {sorted(unknown)} are not joints of the robot")
        return self


class SceneRef(BaseModel):
    """Which scene a world state belongs to; a camera builds its own model from it."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
    robot: Text
    task: Name
    variation: Name | None = None
    seed: int = Field(0, ge=0, lt=2**32)


class WorldState(Message):
    """Everything a renderer needs to draw the scene exactly, plus ground truth for evaluation."""

    scene: SceneRef
    sim_time: float = Field(ge=0)
    qpos: list[float] = Field(max_length=MAX_STATE_VALUES)
    mocap_pos: list[float] = Field(default_factory=list, max_length=MAX_STATE_VALUES)
    mocap_quat: list[float] = Field(default_factory=list, max_length=MAX_STATE_VALUES)
    # Ground truth (the simulator knows it; a real rig leaves it empty).
    object_px: list[float] = Field(default_factory=list, max_length=2)
    goal_px: list[float] = Field(default_factory=list, max_length=2)
    pixel_error: float | None = Field(None, ge=0)
    error_3d_m: float | None = Field(None, ge=0)


class RewardVector(Message):
    """The task function's reward vector for a state change between two frames."""

    cameras: list[Name] = Field(min_length=1, max_length=4)
    seq_a: list[int] = Field(max_length=4)
    seq_b: list[int] = Field(max_length=4)
    r: Vector
    model: Text = ""
    infer_ms: float = Field(0.0, ge=0)


class RewardPairQuery(Message):
    """Ask the reward service for R(a -> b): frame seqs per camera, in camera order."""

    cameras: list[Name] = Field(min_length=1, max_length=4)
    seq_a: list[int] = Field(min_length=1, max_length=4)
    seq_b: list[int] = Field(min_length=1, max_length=4)

    @model_validator(mode="after")
    def _lengths(self) -> RewardPairQuery:
        if not (len(self.cameras) == len(self.seq_a) == len(self.seq_b)):
            raise ValueError("cameras, seq_a and seq_b must have the same length")
        return self


class HeldFrames(BaseModel):
    """The frames a reward service holds of one camera: seqs `lo` to `hi`, oldest to newest (it may
    lack some in between: frames dropped on the way)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
    lo: int = Field(ge=0, lt=2**63)
    hi: int = Field(ge=0, lt=2**63)

    @model_validator(mode="after")
    def _ordered(self) -> HeldFrames:
        if self.lo > self.hi:
            raise ValueError(f"held frames {self.lo}..{self.hi}: lo is after hi")
        return self


class RewardPairReply(Message):
    """Reply to RewardPairQuery: the stacked reward vector, or an error that says why.

    A refusal for frames the service does not hold says so in `missing` and `held` besides the
    error text, so that a client can tell a frame still on its way (newer than all it holds: wait
    for it) from one dropped on the way (it holds newer ones: capture again)."""

    ok: bool
    r: Vector = Field(default_factory=list)
    to_goal: Vector = Field(default_factory=list)
    """R(b -> goal) per camera, stacked like r: what is left to gain from b (about 0 at the goal, near 1
    far out); empty when a camera's model has no goal level (the servo then cannot tell it is done)."""
    level_gap: Vector = Field(default_factory=list)
    """The goal level minus the potential of b per camera, stacked like r: to_goal before its tanh, so it
    keeps growing with the distance where to_goal rounds to 1 (the servo's error with
    ``--learned-signal potential``); empty where to_goal is."""
    error: Text = ""
    model: Text = ""
    infer_ms: float = Field(0.0, ge=0)
    missing: dict[Name, Annotated[list[int], Field(min_length=1, max_length=8)]] = Field(default_factory=dict, max_length=4)
    """The frames of the query the service does not hold, per camera; empty unless that is why it refused."""
    held: dict[Name, HeldFrames] = Field(default_factory=dict, max_length=4)
    """What it held of each camera in `missing` when it replied; a camera of `missing` not named here
    has sent it no frame yet."""
    object_share: dict[Name, Annotated[float, Field(ge=0.0, le=1000.0)]] = Field(default_factory=dict, max_length=4)
    """Per camera whose model knows its object: the share of the object's goal-frame pixels that frame b
    shows in the model's input (about 1 in view, 0 out of the crop); the servo stops where it is low."""


class SectionTiming(BaseModel):
    """Wall time of one section of the servo cycle over a run's moves."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
    median_ms: float = Field(ge=0)
    p99_ms: float = Field(ge=0)
    n: int = Field(ge=0)


class ServoSummary(BaseModel):
    """How one servo run went: what the controller's final `done` status carries.

    Errors are the simulator's ground truth at the start and the end (None on a real rig)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
    stop_reason: Text
    steps: int = Field(ge=0)
    moves: int = Field(ge=0)
    j0_moves: int = Field(ge=0)
    j0_time_s: float = Field(ge=0)
    reestimates: int = Field(ge=0)
    wall_s: float = Field(ge=0)
    j0_source: Name = "probes"  # probes, or the warm start of an earlier run
    move_kinds: dict[Name, int] = Field(default_factory=dict, max_length=16)  # probe, step, return
    probe_kinds: dict[Name, int] = Field(default_factory=dict, max_length=16)  # probes by purpose: j0, reprobe, check, ...
    robot_time_s: float = Field(0.0, ge=0)
    time_to_success_s: float | None = Field(None, ge=0)  # robot time until under schemas.tasks.SUCCESS_PX for good
    start_pixel_error: float | None = Field(None, ge=0)
    start_error_3d_m: float | None = Field(None, ge=0)
    pixel_error: float | None = Field(None, ge=0)
    error_3d_m: float | None = Field(None, ge=0)
    timings: dict[Name, SectionTiming] = Field(default_factory=dict, max_length=16)  # per cycle section
    fallback_after: int | None = Field(None, ge=0)  # servo steps after which the fallback signal took over


# waiting_peers: a robot is there, but not yet (or no longer) the cameras or reward service the servo needs.
Phase = Literal["idle", "waiting_robot", "waiting_peers", "estimating", "servoing", "holding", "done", "error"]


class ControllerStatus(Message):
    """The controller's state, published after every step."""

    phase: Phase
    robot: Text = ""
    task_function: Text = ""
    step: int = Field(0, ge=0)
    j0_moves: int = Field(0, ge=0)
    j0_time_s: float = Field(0.0, ge=0)
    reestimates: int = Field(0, ge=0)
    J: list[list[float]] = Field(default_factory=list, max_length=MAX_REWARD_DIM)
    last_reward: Vector = Field(default_factory=list)
    dq: Joints = Field(default_factory=list)
    stop_reason: Text = ""
    message: str = Field("", max_length=8000)  # for people: what it waits for, why it failed
    summary: ServoSummary | None = None  # phase "done": how the run went (the final status only)
    accumulated_reward: float = 0.0
    goal_gap: Vector = Field(default_factory=list)  # per view, R(here -> goal) where the models know it: ~0 when done
    # Ground truth from world state when the rig is simulated: for monitoring and reports only.
    pixel_error: float | None = Field(None, ge=0)
    error_3d_m: float | None = Field(None, ge=0)


class ServoGoal(Message):
    """A command to the controller: start a servo run, stop it, or hold position."""

    action: Literal["start", "stop", "hold"]
    max_steps: int | None = Field(None, gt=0, le=100_000)


class KeyCount(BaseModel):
    """How many messages or queries on one key ended one way (a reason name, e.g. `schema`, `stale`)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
    key: Text
    reason: Name
    count: int = Field(ge=0)


class Health(Message):
    """A service's health, published every second: what came in per key, what was refused per key
    and reason (the schema, the command gate, a busy query queue), its queue depths, the last error."""

    service: Name
    ident: Name
    received: dict[Text, int] = Field(default_factory=dict, max_length=256)  # key -> messages and queries
    rejected: list[KeyCount] = Field(default_factory=list, max_length=256)
    queues: dict[Name, int] = Field(default_factory=dict, max_length=32)
    last_error: Text = ""


class SimReset(Message):
    """Ask a simulated robot to start over from the seeded start pose (evaluation; sim only)."""

    seed: int = Field(ge=0, lt=2**31)


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.__name__: cls
    for cls in (
        Frame,
        JointCommand,
        JointState,
        RobotInfo,
        WorldState,
        RewardVector,
        RewardPairQuery,
        RewardPairReply,
        ControllerStatus,
        ServoGoal,
        SimReset,
        Health,
    )
}
