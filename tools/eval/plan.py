"""What an evaluation runs: demo sets, models, rows (one controller set-up on one scene) and tables.

Pure: no I/O. A row is identified by a hash of everything that decides its trials, so a row shared
by two tables (Table I's stack_blocks row is Table II's reference and the ablation's baseline)
runs once. Methods:

- ``paper``: the paper's method as written: objective D + D^2/(2 sigma0^2), plain tanh network,
  gray whole frames, bare-hand demos, step pinv(J) R_max;
- ``hand``: our default task function (trainer defaults: state input) on bare-hand demos, gradient step with refine;
- ``tool``: the same on demos with a hand-held copy of the gripper (closes the embodiment gap);
- ``engineered``: colour-blob point-to-point UVS, no learning (the classic baseline).
"""

from __future__ import annotations

import hashlib
import json
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from schemas.tasks import TASKS as CATALOGUE_TASKS
from schemas.tasks import VARIATIONS as CATALOGUE_VARIATIONS

TASKS = tuple(CATALOGUE_TASKS)
VARIATIONS = tuple(CATALOGUE_VARIATIONS)
TABLES = ("I", "II", "III", "ablation", "cameras", "carriers")
METHODS = ("paper", "hand", "tool", "engineered")

Method = Literal["paper", "hand", "tool", "engineered"]


class PlanError(ValueError):
    """The requested tables, tasks, variations or counts do not make a valid plan."""


def _hash(obj: BaseModel) -> str:
    return hashlib.sha256(json.dumps(obj.model_dump(mode="json"), sort_keys=True).encode()).hexdigest()[:12]


class DemoSet(BaseModel):
    """One family of rendered demos; demo i is the same video whatever the count (seeded per index)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    task: str
    carrier: Literal["hand", "gripper-tool"] = "gripper-tool"
    seed: int = 0
    max_frames: int = Field(150, ge=20, le=600)
    size: int = 580
    codec: Literal["mp4", "lossless"] = "mp4"

    def key(self) -> str:
        return f"{self.task}-{self.carrier}-{_hash(self)}"


class TrainOptions(BaseModel):
    """The `eyehand train` options a row varies; everything else is the trainer's default."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    objective: Literal["paper", "ranking"] = "ranking"
    input: Literal["change", "state"] | None = None
    """None: the trainer's choice (state for ranking, change for the paper objective)."""
    antisymmetric: bool | None = None
    progress: bool = True
    crop: bool = True
    colour: Literal["gray", "rgb"] = "rgb"
    size: int = 160
    focus: str = "off"
    """Object-centred input (`eyehand train --focus`): off, auto (the sidecars' colours) or #rrggbb,..."""
    erase: int = Field(0, ge=0, le=8)
    """`eyehand train --erase`: boxes per sample (under focus: gray occluders on the object or target)."""
    epochs: int | None = Field(None, ge=1, le=1000, description="None: the trainer's default")
    time_budget_s: float = Field(0.0, ge=0, description="0: none, so the epochs done do not depend on the machine's load")
    seed: int = 0

    def cli_args(self) -> list[str]:
        out = ["--objective", self.objective, "--colour", self.colour, "--size", str(self.size),
               "--time-budget", f"{self.time_budget_s:g}", "--seed", str(self.seed)]
        if self.epochs is not None:
            out += ["--epochs", str(self.epochs)]
        if self.input is not None:
            out += ["--input", self.input]
        if self.antisymmetric is not None:
            out.append("--antisymmetric" if self.antisymmetric else "--no-antisymmetric")
        out.append("--progress" if self.progress else "--no-progress")
        out.append("--crop" if self.crop else "--no-crop")
        out += ["--focus", self.focus, "--erase", str(self.erase)]  # explicit: train's defaults depend on the demos
        return out


class ModelSpec(BaseModel):
    """A task function for one camera: the first `count` demos of a set, trained with `train`."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    demos: DemoSet
    count: int = Field(ge=1, le=500)
    camera: str = "main"
    d: int = Field(3, ge=1, le=64)
    train: TrainOptions = TrainOptions()

    def key(self) -> str:
        return f"{self.demos.task}-{self.camera}-{self.count}-{_hash(self)}"


class RowSpec(BaseModel):
    """One controller set-up on one scene; its trials are the plan's seeds."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    task: str
    variation: str | None = None
    method: Method
    controller: Literal["learned", "engineered"]
    cameras: tuple[str, ...] = ("main",)
    step: Literal["transpose", "pinv"] = "transpose"
    models: tuple[ModelSpec, ...] = ()
    goal_demos: DemoSet | None = None
    """Engineered: the desired view is the last frame of demo 0 of this set, per camera (teaching by showing)."""
    max_steps: int = Field(60, ge=1, le=10_000)
    refine: bool | None = None
    """Learned: the controller's --refine (None: its default, on)."""

    def key(self) -> str:
        return _hash(self)

    def label(self) -> str:
        parts = [self.task + (f"/{self.variation}" if self.variation else ""), self.method]
        if self.models:
            parts.append(f"{self.models[0].count} demos")
        if len(self.cameras) > 1:
            parts.append(f"{len(self.cameras)} cameras")
        return ", ".join(parts)


class TableEntry(BaseModel):
    """A line of a report table: which row it shows and what it stands for."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    table: str
    label: str
    row: str  # RowSpec.key()
    paper: str | None = None  # key into tools.eval.paper for this table (task, variation or demo count)


class Plan(BaseModel):
    model_config = ConfigDict(extra="forbid")
    rows: dict[str, RowSpec]
    tables: dict[str, list[TableEntry]]
    seeds: list[int]

    def models(self) -> dict[str, ModelSpec]:
        """Every model the rows need, by key (trained once each)."""
        return {m.key(): m for r in self.rows.values() for m in r.models}

    def demo_needs(self) -> dict[str, tuple[DemoSet, int, tuple[str, ...]]]:
        """Per demo set: the set, how many demos the largest model uses, and which cameras to render."""
        need: dict[str, tuple[DemoSet, int, set[str]]] = {}
        uses = [(m.demos, m.count, {m.camera}) for m in self.models().values()]
        uses += [(r.goal_demos, 1, set(r.cameras)) for r in self.rows.values() if r.goal_demos is not None]
        for demos, count, cameras in uses:
            ds, n, cams = need.get(demos.key(), (demos, 0, set()))
            need[demos.key()] = (ds, max(n, count), cams | cameras)
        return {k: (ds, n, tuple(sorted(cams, key=lambda c: (c != "main", c)))) for k, (ds, n, cams) in need.items()}


class PlanSettings(BaseModel):
    """What `eyehand eval` was asked for; `build_plan` turns it into rows."""

    model_config = ConfigDict(extra="forbid")
    tables: tuple[str, ...] = TABLES
    tasks: tuple[str, ...] = TASKS
    variations: tuple[str, ...] = VARIATIONS
    trials: int = Field(10, ge=1, le=1000)
    seed: int = Field(0, ge=0, le=2**31 - 1000)
    demos: int = Field(11, ge=1, le=500, description="demos per model (the paper: 11)")
    extra_demos: int | None = Field(60, ge=1, le=500, description="Table I extra row with this many demos (None: none)")
    demo_counts: tuple[int, ...] = (1, 5, 11)
    max_frames: int = Field(150, ge=20, le=600)
    epochs: int | None = Field(None, ge=1, le=1000, description="None: the trainer's default")
    max_steps: int = Field(60, ge=1, le=10_000)
    methods: tuple[str, ...] = METHODS
    codec: Literal["mp4", "lossless"] = Field("mp4", description="demo videos (lossless: no codec noise)")

    @field_validator("tables", "tasks", "variations", "methods")
    @classmethod
    def _known(cls, v: tuple[str, ...], info) -> tuple[str, ...]:
        allowed = {"tables": TABLES, "tasks": TASKS, "variations": VARIATIONS, "methods": METHODS}[info.field_name]
        bad = [t for t in v if t not in allowed]
        if bad:
            raise ValueError(f"{info.field_name} {bad} invalid: choose from {', '.join(allowed)}")
        if not v and info.field_name != "variations":  # no variations is a plan without Table II rows
            raise ValueError(f"{info.field_name}: give at least one, from {', '.join(allowed)}")
        return v

    @field_validator("demo_counts")
    @classmethod
    def _counts(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if not v or any(not 1 <= c <= 500 for c in v):
            raise ValueError(f"demo counts {list(v)} invalid: each in 1..500")
        return tuple(sorted(set(v)))


QUICK = dict(trials=2, demos=3, extra_demos=None, demo_counts=(1, 3), max_frames=60, epochs=4, max_steps=30,
             tasks=("stack_blocks",), variations=("change_target1",), tables=("I", "II", "III"),
             methods=("tool", "engineered"))
"""`--quick`: few trials, one task, small demo sets and short training (tests, a first report)."""


def build_plan(s: PlanSettings) -> Plan:
    rows: dict[str, RowSpec] = {}
    tables: dict[str, list[TableEntry]] = {}

    def demo_set(task: str, carrier: str) -> DemoSet:
        return DemoSet(task=task, carrier=carrier, max_frames=s.max_frames, codec=s.codec)

    def row(task: str, method: str, *, count: int | None = None, variation: str | None = None,
            cameras: tuple[str, ...] = ("main",), step: str | None = None, train: TrainOptions | None = None,
            refine: bool | None = None) -> RowSpec:
        count = count or s.demos
        if method == "engineered":
            r = RowSpec(task=task, variation=variation, method="engineered", controller="engineered", cameras=cameras,
                        step=step or "transpose", goal_demos=demo_set(task, "gripper-tool"), max_steps=s.max_steps)
        else:
            if train is None:
                train = (TrainOptions(objective="paper", antisymmetric=False, colour="gray", crop=False, epochs=s.epochs)
                         if method == "paper" else TrainOptions(epochs=s.epochs))
            carrier = "gripper-tool" if method == "tool" else "hand"
            models = tuple(ModelSpec(demos=demo_set(task, carrier), count=count, camera=c, d=CATALOGUE_TASKS[task].dof, train=train)
                           for c in cameras)
            r = RowSpec(task=task, variation=variation, method=method, controller="learned", cameras=cameras,
                        step=step or ("pinv" if method == "paper" else "transpose"), models=models,
                        max_steps=s.max_steps, refine=refine)
        rows.setdefault(r.key(), r)
        return r

    def add(table: str, label: str, r: RowSpec, paper: str | None = None) -> None:
        tables.setdefault(table, []).append(TableEntry(table=table, label=label, row=r.key(), paper=paper))

    # The reference learned method of Tables II/III, the ablation and the camera rows: the best one asked for.
    ref = next((m for m in ("tool", "hand", "paper") if m in s.methods), "tool")
    base_task = "stack_blocks"
    if "I" in s.tables:
        for task in s.tasks:
            for m in s.methods:
                add("I", f"{task}: {m}", row(task, m), paper=task)
            if s.extra_demos and s.extra_demos != s.demos:
                add("I", f"{task}: {ref}, {s.extra_demos} demos", row(task, ref, count=s.extra_demos), paper=task)
    if "II" in s.tables:
        for v in s.variations:
            add("II", f"{v}: {ref}", row(base_task, ref, variation=v), paper=v)
            if "engineered" in s.methods:
                add("II", f"{v}: engineered", row(base_task, "engineered", variation=v), paper=v)
    if "III" in s.tables:
        counts = sorted(set(s.demo_counts) | {s.demos})
        for n in counts:
            add("III", f"plug_in: {ref}, {n} demos", row("plug_in", ref, count=n), paper=str(n))
    if "ablation" in s.tables:
        base = TrainOptions(epochs=s.epochs)
        add("ablation", "default (all improvements)", row(base_task, "tool"))
        add("ablation", "paper objective (no ranking, so no progress ranking either)",
            row(base_task, "tool", train=base.model_copy(update={"objective": "paper", "antisymmetric": True})))
        add("ablation", "no antisymmetry", row(base_task, "tool", train=base.model_copy(update={"antisymmetric": False})))
        add("ablation", "no progress ranking", row(base_task, "tool", train=base.model_copy(update={"progress": False})))
        add("ablation", "no input crop", row(base_task, "tool", train=base.model_copy(update={"crop": False})))
        add("ablation", "step pinv(J) R_max", row(base_task, "tool", step="pinv"))
        add("ablation", "the paper's input: T(ds) of the state change",
            row(base_task, "tool", train=base.model_copy(update={"input": "change"})))
        add("ablation", "no refine (fixed trust region)", row(base_task, "tool", refine=False))
    if "cameras" in s.tables:
        for m in (ref, "engineered"):
            for cams in (("main",), ("main", "side")):
                add("cameras", f"{m}, {len(cams)} camera{'s' if len(cams) > 1 else ''}", row(base_task, m, cameras=cams))
    if "carriers" in s.tables:
        # Bare hand against the hand-held gripper copy, each with whole frames (cameras main and
        # side) and with object-centred input (main and left: side sees a robot finger, not the
        # object). Occluders are used for the hand only: its fingers cover other parts of the block
        # than the robot's, while for the tool they cost precision (reports/archive/carriers11).
        for m, erase in (("hand", 2), ("tool", 0)):
            focus = TrainOptions(epochs=s.epochs, focus="auto", erase=erase)
            add("carriers", f"{m}, whole frames, main+side", row(base_task, m, cameras=("main", "side")))
            add("carriers", f"{m}, object-centred (--focus auto{f' --erase {erase}' if erase else ''}), main+left",
                row(base_task, m, cameras=("main", "left"), train=focus))
    if not rows:
        raise PlanError(f"tables {list(s.tables)} with tasks {list(s.tasks)} and variations {list(s.variations)} "
                        "plan no rows")
    return Plan(rows=rows, tables=tables, seeds=[s.seed + i for i in range(s.trials)])
