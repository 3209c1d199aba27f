"""What an evaluation runs: demo sets, models, rows (one controller set-up on one scene) and tables.

Pure: no I/O. A row is identified by a hash of everything that decides its trials, so a row shared
by two tables runs once (Table I's stack_blocks hand row is the ablation's baseline, a camera row
and Table III's first draw at that many demos), and a model shared by two rows is trained once
(Table II's rows use Table I's models on varied scenes). Methods:

- ``paper``: the paper's method as written: objective D + D^2/(2 sigma0^2), plain tanh network,
  gray whole frames, camera main only, bare-hand demos, the reward signal, step pinv(J) R_max;
- ``hand``: today's recipe: bare-hand demos, cameras main and left, `eyehand train`'s own defaults
  (which read the demo sidecars), the controller's own defaults (the potential as the error where the
  models know their goal level); for a task whose object or target colour is too pale to pick out by
  hue the demos hide the scene (`learned_recipe`);
- ``tool``: the same on demos with a hand-held copy of the gripper;
- ``engineered``: colour-blob point-to-point UVS on cameras main and left, no learning (the
  classic baseline; its desired views are the last frames of a gripper-tool demo).

Tables: I (every task and method, plus stack_blocks with more demos), II (variations of
stack_blocks), III (plug_in and stack_blocks by demo count, each count on several independent demo
draws), the ablation (the recipe with one change from the paper switched back per row) and the
cameras table (one camera against two).
"""

from __future__ import annotations

from typing import Literal, NamedTuple

from pydantic import BaseModel, ConfigDict, Field, field_validator

from schemas.tasks import TASKS as CATALOGUE_TASKS
from schemas.tasks import VARIATIONS as CATALOGUE_VARIATIONS
from tools.provenance import digest

TASKS = tuple(CATALOGUE_TASKS)
VARIATIONS = tuple(CATALOGUE_VARIATIONS)
TABLES = ("I", "II", "III", "ablation", "cameras")
REWARD_SIGNAL = ("--learned-signal", "reward")
"""The paper's servo signal, the reward R(a -> b) (the controller's default is auto: the potential
where the models know their goal level)."""
METHODS = ("paper", "hand", "tool", "engineered")
ROBOT_NAMES = ("arm6", "gantry3")
"""The simulator's built-in robots (services.scene.robots; not imported here: it loads MuJoCo)."""
TABLE_III_TASKS = ("plug_in", "stack_blocks")
"""Table III's tasks (those of --tasks among them); the paper's Table III is plug_in only."""
RECIPE_CAMERAS = ("main", "left")
"""Learned and engineered rows: one camera cannot see depth; left sees the object where side sees a robot finger."""

Method = Literal["paper", "hand", "tool", "engineered"]


class PlanError(ValueError):
    """The requested tables, tasks, variations or counts do not make a valid plan."""


def _hash(obj: BaseModel) -> str:
    return digest(obj.model_dump(mode="json"), 12)


class DemoSet(BaseModel):
    """One family of rendered demos; demo i is the same video whatever the count (seeded per index)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    task: str
    carrier: Literal["hand", "gripper-tool"] = "gripper-tool"
    seed: int = 0
    """The demo draw: sets of different seeds share no demo."""
    max_frames: int = Field(150, ge=20, le=600)
    size: int = 580
    codec: Literal["mp4", "lossless"] = "mp4"
    hide_carrier: bool = False
    """`eyehand demos generate --hide-carrier`: the hand (or tool) painted gray from the renderer's segmentation."""
    hide_scene: bool = False
    """`eyehand demos generate --hide-scene`: everything but the object and the target painted gray."""

    def key(self) -> str:
        return f"{self.task}-{self.carrier}-{_hash(self)}"


class TrainOptions(BaseModel):
    """The `eyehand train` options a row varies; everything else (None here too) is the trainer's default."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    objective: Literal["paper", "ranking"] = "ranking"
    input: Literal["change", "state"] | None = None
    """None: the trainer's choice (state for ranking, change for the paper objective)."""
    antisymmetric: bool | None = None
    progress: bool = True
    crop: bool = True
    colour: Literal["gray", "rgb"] = "rgb"
    size: int = 112
    """train's default (TrainSettings.size and `eyehand train --size`; a test keeps them equal): the plan module
    does not load torch."""
    focus: str | None = None
    """Object-centred input (`eyehand train --focus`): off, auto (the sidecars' colours) or #rrggbb,...;
    None: train's default, which follows the demo sidecars."""
    erase: int | None = Field(None, ge=0, le=8)
    """`eyehand train --erase`: boxes per sample (under focus: gray occluders on the object or target);
    None: train's default, which follows the demo sidecars."""
    goal_peak: float | None = Field(None, ge=0)
    """`eyehand train --goal-peak` weight (0: off); None: train's default."""
    epochs: int | None = Field(None, ge=1, le=1000, description="None: the trainer's default")
    time_budget_s: float = Field(0.0, ge=0, description="0: none, so the epochs done do not depend on the machine's load")
    seed: int = 0
    extra: tuple[str, ...] = ()
    """More `eyehand train` arguments (eval --train-args), after the ones above."""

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
        if self.focus is not None:
            out += ["--focus", self.focus]
        if self.erase is not None:
            out += ["--erase", str(self.erase)]
        if self.goal_peak is not None:
            out += ["--goal-peak", f"{self.goal_peak:g}"]
        return out + list(self.extra)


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
    robot: str = "arm6"
    """The robot the row's trials drive; its models are the same whichever (they learn from human demos)."""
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
    servo_args: tuple[str, ...] = ()
    """More `eyehand run controller` arguments (eval --servo-args), after the ones the row sets."""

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


class Recipe(NamedTuple):
    """How the learned rows (hand, tool) of a task are made beyond train's own defaults."""

    cameras: tuple[str, ...]
    hide_carrier: bool
    hide_scene: bool


HIDE_SCENE = ("pale", "all", "none")


def learned_recipe(task: str, hide_scene: str = "pale") -> Recipe:
    """The recipe of a task's hand and tool rows: cameras main and left, and demos rendered with the
    scene hidden where a part of the object or the target is too pale for object-centred input.

    Object-centred input (train's default `--focus auto` from the sidecars) keeps the pixels of the
    object's and target's colours, picked out by hue; a pale part (plug_in's white socket,
    screw_driver's gray shaft, whose tip is what reaches the goal) has no hue to pick, so it would
    vanish from the input. For such a task the demos are rendered with everything but the object
    and the target painted gray by the renderer's segmentation (`--hide-scene`), which works for any
    colour, and the eval's sim camera renders alike for such a model. hide_scene: "pale" (that rule),
    "all" (every task so), "none" (no task; pale tasks hide only their carrier: whole frames)."""
    # here, not at the top: they load cv2 and MuJoCo, and the plan module stays light to import
    from services.reward.preprocess import MIN_FOCUS_SATURATION, saturation
    from services.scene.scene import task_colours

    if hide_scene not in HIDE_SCENE:
        raise ValueError(f"hide_scene {hide_scene!r} invalid: choose from {', '.join(HIDE_SCENE)}")
    pale = any(saturation(rgb) < MIN_FOCUS_SATURATION for rgb in task_colours(task))
    scene = hide_scene == "all" or (pale and hide_scene == "pale")
    return Recipe(cameras=RECIPE_CAMERAS, hide_carrier=pale and not scene, hide_scene=scene)


class PlanSettings(BaseModel):
    """What `eyehand eval` was asked for; `build_plan` turns it into rows."""

    model_config = ConfigDict(extra="forbid")
    tables: tuple[str, ...] = TABLES
    tasks: tuple[str, ...] = TASKS
    variations: tuple[str, ...] = VARIATIONS
    trials: int = Field(10, ge=1, le=1000)
    seed: int = Field(0, ge=0, le=2**31 - 1000)
    demos: int = Field(11, ge=1, le=500, description="demos per model (the paper: 11)")
    extra_demos: int | None = Field(None, ge=1, le=500,
                                    description="Table I extra stack_blocks row with this many demos (None: none). "
                                                "Off by default: 60 demos cost the training of 11 models of 11 demos")
    demo_counts: tuple[int, ...] = (1, 5, 11)
    draws: int = Field(3, ge=1, le=50, description="Table III: independent demo draws per count (demo seeds 0..draws-1)")
    max_frames: int = Field(150, ge=20, le=600)
    epochs: int | None = Field(None, ge=1, le=1000, description="None: the trainer's default")
    max_steps: int = Field(60, ge=1, le=10_000)
    methods: tuple[str, ...] = METHODS
    codec: Literal["mp4", "lossless"] = Field("mp4", description="demo videos (lossless: no codec noise)")
    train_args: tuple[str, ...] = ()
    """More `eyehand train` arguments for every row of today's recipe (hand, tool and the tables built on
    them, not the paper's rows): a recipe change measured through the services."""
    servo_args: tuple[str, ...] = ()
    """More controller arguments for the same rows."""
    robot: str = "arm6"
    """The robot every row drives (the models do not depend on it: they learn from the demos)."""
    hide_scene: Literal["pale", "all", "none"] = "pale"
    """Which tasks' hand and tool demos (and cameras) hide the scene: learned_recipe."""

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

    @field_validator("robot")
    @classmethod
    def _robot(cls, v: str) -> str:
        if v not in ROBOT_NAMES:
            raise ValueError(f"robot {v!r} invalid: choose from {', '.join(ROBOT_NAMES)}")
        return v

    @field_validator("demo_counts")
    @classmethod
    def _counts(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if not v or any(not 1 <= c <= 500 for c in v):
            raise ValueError(f"demo counts {list(v)} invalid: each in 1..500")
        return tuple(sorted(set(v)))


QUICK = dict(trials=2, demos=3, extra_demos=None, demo_counts=(1, 3), draws=1, max_frames=60, epochs=4, max_steps=30,
             tasks=("stack_blocks",), variations=("change_target1",), tables=("I", "II", "III"),
             methods=("hand", "engineered"))
"""`--quick`: few trials, one task, one demo draw, small demo sets and short training (tests, a first report)."""

PAPER_TRAIN = dict(objective="paper", antisymmetric=False, colour="gray", crop=False, focus="off", erase=0)
"""The paper's training as written. Focus and erase explicit: train's defaults follow the demo
sidecars (object-centred input with occluders for bare-hand stack_blocks demos), the paper saw whole frames."""


def reference_method(methods: tuple[str, ...]) -> str:
    """The learned method of Tables II/III, the ablation and the cameras table: hand (the recipe)
    when asked for, else tool, else paper; hand when no learned method is asked for at all."""
    return next((m for m in ("hand", "tool", "paper") if m in methods), "hand")


def build_plan(s: PlanSettings) -> Plan:
    rows: dict[str, RowSpec] = {}
    tables: dict[str, list[TableEntry]] = {}

    def demo_set(task: str, carrier: str, draw: int = 0, recipe: Recipe | None = None) -> DemoSet:
        return DemoSet(task=task, carrier=carrier, seed=draw, max_frames=s.max_frames, codec=s.codec,
                       hide_carrier=bool(recipe and recipe.hide_carrier), hide_scene=bool(recipe and recipe.hide_scene))

    def row(task: str, method: str, *, count: int | None = None, variation: str | None = None,
            cameras: tuple[str, ...] | None = None, step: str | None = None, train: TrainOptions | None = None,
            refine: bool | None = None, draw: int = 0, servo: tuple[str, ...] = ()) -> RowSpec:
        """servo: controller arguments of this row, after --servo-args (so they win)."""
        count = count or s.demos
        if method == "engineered":
            # the desired views do not depend on how a task function would see the demos
            cams = cameras or RECIPE_CAMERAS
            r = RowSpec(task=task, variation=variation, robot=s.robot, method="engineered", controller="engineered", cameras=cams,
                        step=step or "transpose", goal_demos=demo_set(task, "gripper-tool"), max_steps=s.max_steps)
            rows.setdefault(r.key(), r)
            return r
        if method == "paper":
            cams = cameras or ("main",)
            demos = demo_set(task, "hand", draw)
            train = train or TrainOptions(**PAPER_TRAIN, epochs=s.epochs)
        else:
            recipe = learned_recipe(task, s.hide_scene)
            cams = cameras or recipe.cameras
            demos = demo_set(task, "gripper-tool" if method == "tool" else "hand", draw, recipe)
            train = train or TrainOptions(epochs=s.epochs, extra=s.train_args)
        models = tuple(ModelSpec(demos=demos, count=count, camera=c, d=CATALOGUE_TASKS[task].dof, train=train)
                       for c in cams)
        r = RowSpec(task=task, variation=variation, robot=s.robot, method=method, controller="learned", cameras=cams,
                    step=step or ("pinv" if method == "paper" else "transpose"), models=models,
                    max_steps=s.max_steps, refine=refine,
                    servo_args=REWARD_SIGNAL if method == "paper" else (*s.servo_args, *servo))
        rows.setdefault(r.key(), r)
        return r

    def add(table: str, label: str, r: RowSpec, paper: str | None = None) -> None:
        tables.setdefault(table, []).append(TableEntry(table=table, label=label, row=r.key(), paper=paper))

    ref = reference_method(s.methods)
    base_task = "stack_blocks"
    if "I" in s.tables:
        for task in s.tasks:
            for m in s.methods:
                add("I", f"{task}: {m}", row(task, m), paper=task)
            # more demos on one task only: a long training per model, and stack_blocks is the task
            # the other tables vary
            if task == base_task and s.extra_demos and s.extra_demos != s.demos:
                add("I", f"{task}: {ref}, {s.extra_demos} demos", row(task, ref, count=s.extra_demos), paper=task)
    if "II" in s.tables:
        for v in s.variations:
            add("II", f"{v}: {ref}", row(base_task, ref, variation=v), paper=v)
            if "engineered" in s.methods:
                add("II", f"{v}: engineered", row(base_task, "engineered", variation=v), paper=v)
    if "III" in s.tables:
        # each count on independent demo draws: which demos were drawn decides a small set's success
        # as much as its size; draw 0 with s.demos demos is Table I's row
        counts = sorted(set(s.demo_counts) | {s.demos})
        for task in [t for t in TABLE_III_TASKS if t in s.tasks]:
            for n in counts:
                for d in range(s.draws):
                    add("III", f"{task}: {ref}, {n} demos, draw {d}", row(task, ref, count=n, draw=d),
                        paper=str(n) if task == "plug_in" else None)
    if "ablation" in s.tables:
        # the recipe with one change from the paper switched back per row (from the paper's method
        # itself there is nothing to switch back)
        abl = ref if ref != "paper" else "hand"
        base = TrainOptions(epochs=s.epochs, extra=s.train_args)

        def switched(**update) -> TrainOptions:
            return base.model_copy(update=update)

        add("ablation", "default (all improvements)", row(base_task, abl))
        add("ablation", "paper objective (no ranking, so no progress ranking either)",
            row(base_task, abl, train=switched(objective="paper", antisymmetric=True)))
        # no "no antisymmetry" row: the state input g(b) - g(a) is antisymmetric by construction, so the
        # switch trained the default's model again (its row repeated the default's trials exactly)
        add("ablation", "no progress ranking", row(base_task, abl, train=switched(progress=False)))
        add("ablation", "no input crop", row(base_task, abl, train=switched(crop=False)))
        add("ablation", "gray input", row(base_task, abl, train=switched(colour="gray")))
        add("ablation", "whole frames (--focus off --erase 0)", row(base_task, abl, train=switched(focus="off", erase=0)))
        add("ablation", "no goal peak (--goal-peak 0)", row(base_task, abl, train=switched(goal_peak=0.0)))
        add("ablation", "the paper's servo signal: the reward R(a -> b) (--learned-signal reward)",
            row(base_task, abl, servo=REWARD_SIGNAL))
        # the step rule and the trust region's refine are the reward signal's (the potential's step is J^+ e)
        add("ablation", "step pinv(J) R_max (reward signal)", row(base_task, abl, step="pinv", servo=REWARD_SIGNAL))
        add("ablation", "the paper's input: T(ds) of the state change", row(base_task, abl, train=switched(input="change")))
        add("ablation", "no refine (fixed trust region, reward signal)", row(base_task, abl, refine=False, servo=REWARD_SIGNAL))
    if "cameras" in s.tables:
        for m in (ref, "engineered"):
            for cams in (("main",), RECIPE_CAMERAS):
                add("cameras", f"{m}, {'+'.join(cams)}", row(base_task, m, cameras=cams))
    if not rows:
        raise PlanError(f"tables {list(s.tables)} with tasks {list(s.tasks)} and variations {list(s.variations)} "
                        "plan no rows")
    return Plan(rows=rows, tables=tables, seeds=[s.seed + i for i in range(s.trials)])
