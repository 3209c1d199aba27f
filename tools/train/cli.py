"""`eyehand train DEMO_DIR_OR_FILES... --task T --out MODEL`: learn a task function (InMaxEnt IRL)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DESCRIPTION = """\
Learn a task function T(ds) -> R in [-1,1]^d from demonstration videos (mp4/avi or folders of
frames) by InMaxEnt IRL. Samples are state changes ds+ = (s[t+k] - s[t]) mod 256 and their
reverse ds-. Defaults are the variant that worked in our trials (docs/architecture.md, "Known pitfalls"):
logistic ranking with an antisymmetric network (T(0) = 0), temporal-progress ranking, colour
input, the workspace crop from the demo sidecars and, where the sidecars name the object's and
target's colours, object-centred input (the carrier, hand or robot, hidden), with occluders for
bare-hand demos. `--objective paper` is the paper's
Algorithm 1 as written (maximise D + D^2/(2 sigma0^2); the network is then not antisymmetric
unless --antisymmetric). Writes MODEL (safetensors), MODEL.json (metadata and diagnostics) and a
learning-curve PNG beside it. Diagnostics are printed on held-out demos; select models by
closed-loop success, not by these figures.
"""


def _box(text: str) -> tuple[int, int, int, int]:
    parts = [p for p in text.replace(" ", "").split(",") if p]
    if len(parts) != 4:
        raise argparse.ArgumentTypeError(f"crop box {text!r} is invalid: use x0,y0,x1,y1 in source pixels")
    try:
        return tuple(int(p) for p in parts)  # type: ignore[return-value]
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"crop box {text!r} is invalid: integers x0,y0,x1,y1") from e


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(p) for p in text.split(",") if p.strip())
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers") from e


def _floats(text: str) -> tuple[float, ...]:
    if text.strip().lower() == "off":
        return ()
    try:
        return tuple(float(p) for p in text.split(",") if p.strip())
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from e


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = DESCRIPTION
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("demos", nargs="*", metavar="DEMO_DIR_OR_FILES",
                        help="demo videos, frame folders, or folders holding them (optional with --resume)")
    parser.add_argument("--task", default=None,
                        help="task name stored in the model (default: the one the demo sidecars name, else stack_blocks)")
    parser.add_argument("--out", required=True, type=Path, help="model file to write, e.g. runs/stack.safetensors")
    parser.add_argument("--d", type=int, default=3, help="task DOF d: length of the reward vector (default 3)")
    g = parser.add_argument_group("input")
    g.add_argument("--size", type=int, default=112,  # TrainSettings.size (a test keeps them equal)
                   help="network input side in pixels, of the workspace crop (default %(default)s)")
    g.add_argument("--colour", "--color", choices=("gray", "rgb"), default="rgb", help="input colour (default rgb)")
    g.add_argument("--crop", dest="crop", action="store_true", default=True,
                   help="use the workspace crop box from the demo sidecars (default on; no effect without one)")
    g.add_argument("--no-crop", dest="crop", action="store_false", help="use whole frames")
    g.add_argument("--crop-box", type=_box, default=None, metavar="X0,Y0,X1,Y1",
                   help="explicit crop box in source pixels (e.g. for webcam videos)")
    g.add_argument("--focus", default=None, metavar="off|auto|#RRGGBB,...",
                   help="object-centred input: keep only pixels of the object's and target's colours, the rest "
                        "gray, so the carrier (hand or robot arm) is hidden; auto reads the colours from the "
                        "demo sidecars (default: auto where the sidecars name two saturated colours, else off, "
                        "e.g. for webcam videos: pass the colours then)")
    g.add_argument("--gap", type=int, default=2, help="frame gap k of the samples (default 2)")
    g.add_argument("--input", choices=("change", "state"), default=None,
                   help="state: T(a, b) = tanh(g(b) - g(a)) with g seeing whole frames, so the static target is in "
                        "view (default for ranking); change: T(ds), the paper's network on the state change "
                        "(default for --objective paper)")
    g.add_argument("--head", choices=("flat", "keypoints"), default="flat",
                   help="what the last layers read: flat, the whole feature map (the paper's network; default), or "
                        "keypoints, each feature map's soft-argmax position and mass, so the reward is a function of "
                        "where things are")
    o = parser.add_argument_group("objective")
    o.add_argument("--objective", choices=("paper", "ranking"), default="ranking",
                   help="ranking: -log sigmoid(D/tau) (default); paper: maximise D + D^2/(2 sigma0^2)")
    o.add_argument("--antisymmetric", dest="antisymmetric", action="store_true", default=None,
                   help="T(ds) = tanh(g(ds) - g(-ds mod 256)): T(0) = 0 (default for ranking)")
    o.add_argument("--no-antisymmetric", dest="antisymmetric", action="store_false",
                   help="plain tanh network (default for paper)")
    o.add_argument("--progress", dest="progress", action="store_true", default=True,
                   help="temporal progress ranking R(t->t+2k) > R(t->t+k) > 0 > R(t->t-k) (default on, ranking only)")
    o.add_argument("--no-progress", dest="progress", action="store_false", help="plain pair ranking only")
    o.add_argument("--progress-gaps", type=_ints, default=(1, 2), metavar="1,2[,4]",
                   help="progress step sizes as multiples of --gap (default 1,2)")
    o.add_argument("--progress-weight", type=float, default=1.0, help="weight of the progress terms (default 1)")
    o.add_argument("--cross-demo", type=float, default=0.5, metavar="MARGIN",
                   help="state input: also rank frames of different demos when one is MARGIN further through its "
                        "demo (all demos end at the same goal; default 0.5; 0: off)")
    o.add_argument("--regulariser-share", type=float, default=1.0, metavar="SHARE",
                   help="the goal peak, away negatives and cross-demo pairs each draw this share of a minibatch's size "
                        "(default 1; under 1 trains faster on fewer of their draws)")
    o.add_argument("--goal-peak", type=float, default=1.0, metavar="WEIGHT",
                   help="object-centred RGB input: the last frames of each demo with the object moved a few pixels "
                        "out of its goal must score lower, twice as far lower again, so the reward peaks at the goal "
                        "(default weight 1; 0: off)")
    o.add_argument("--goal-frames", type=int, default=3, metavar="N",
                   help="how many of each demo's last frames show the object at its goal (default 3)")
    o.add_argument("--goal-reach", type=float, default=None, metavar="SHARE",
                   help="goal-peak moves reach this share of the input side, out to where the servo starts "
                        "(default 0.35; 0.5 for carrier-hidden demos)")
    o.add_argument("--goal-reach-far", type=float, default=None, metavar="SHARE",
                   help="half the goal-peak moves reach this share instead of --goal-reach (one task function on "
                        "both reaches; default off)")
    o.add_argument("--ensemble", type=_floats, default=None, metavar="REACH,REACH|off",
                   help="train one task function per goal reach listed (each a training run) and write them as "
                        "one model file, served as their mean, e.g. 0.35,0.5 (default: two, --goal-reach and 0.8, "
                        "wherever the goal peak applies; off: one task function; a single value: one, with that "
                        "reach)")
    o.add_argument("--goal-scale", type=float, default=1.4, metavar="FACTOR",
                   help="goal-peak moves also scale the object by up to FACTOR, as a move along a camera's ray "
                        "looks (default 1.4; 1: no scaling)")
    o.add_argument("--goal-behind", type=float, default=0.0, metavar="SHARE",
                   help="goal-peak: this share of the displaced copies is drawn behind the target (covered by it) "
                        "and smaller, as a block beyond the target looks, so a block sunk behind the target is not "
                        "taken for the goal (default 0: off)")
    o.add_argument("--goal-gone", type=float, default=0.0, metavar="WEIGHT",
                   help="goal-peak: the goal frames with the object taken out must score below every displaced copy, "
                        "so an object outside a camera's input is not taken for the goal (default 0: off)")
    o.add_argument("--away", type=float, default=1.0, metavar="WEIGHT",
                   help="away negatives: any demo frame with its object moved further from where that demo's object "
                        "ends must score lower than the frame itself, so the field points to the goal far from it "
                        "too (object-centred input with the goal peak, else off; default 1; 0: off)")
    o.add_argument("--away-reach", type=float, default=0.2, metavar="SHARE",
                   help="away moves reach up to this share of the input side (default 0.2)")
    o.add_argument("--away-gone", type=float, default=1.0, metavar="WEIGHT",
                   help="with --away: the away frames with their object taken out must score below the frame "
                        "itself, so driving the object out of a camera's view never pays (default 1; 0: off)")
    o.add_argument("--goal-ratio", type=float, default=2.0, metavar="R",
                   help="goal-peak pairs: the far move is at least R times the near one (drawn from [R, 2]; "
                        "default 2: exactly twice); under 2 the ranking also orders nearby places far from the goal")
    o.add_argument("--tau", type=float, default=0.2, help="temperature of the logistic ranking loss (default 0.2)")
    o.add_argument("--sigma0-sq", type=float, default=0.16,
                   help="paper objective's sigma0^2 (default 0.16: bound 2(1+1/sigma0^2) = 14.5)")
    o.add_argument("--confidence", type=float, default=None, metavar="ALPHA",
                   help="derive sigma0^2 from a confidence level 0<alpha<1: sigma0 = 1/Phi^-1((1+alpha)/2) "
                        "(0.9876 gives 0.16)")
    t = parser.add_argument_group("optimisation")
    t.add_argument("--epochs", type=int, default=None,
                   help="epochs over all samples per task function (default 8, shared among an ensemble's "
                        "members: 4 each for two)")
    t.add_argument("--batch-size", type=int, default=32, help="minibatch size (default 32)")
    t.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    t.add_argument("--weight-decay", type=float, default=None,
                   help="Adam weight decay (default 1e-3 for --input change, 0 for --input state)")
    t.add_argument("--dropout", type=float, default=0.3, help="dropout before the last layer (default 0.3)")
    t.add_argument("--noise-floor", type=int, default=0,
                   help="drop changes of at most this many grey levels, i.e. the codec noise of mp4 demo videos that raw "
                        "live frames lack (4 matches mp4v; default 0: off)")
    t.add_argument("--shift", type=int, default=4, metavar="PX",
                   help="augmentation: random shift of each state change by up to PX input pixels (default 4; 0 off)")
    t.add_argument("--erase", type=int, default=None, metavar="N",
                   help="augmentation: N boxes per sample, the same in both frames; under focus gray occluders on "
                        "the object, else random single-colour boxes (default: 2 for object-centred bare-hand "
                        "demos, 4 for carrier-hidden ones, else 0)")
    t.add_argument("--erase-size", type=float, default=None, metavar="SHARE",
                   help="largest --erase box side as a share of the input side (default: 0.35 for carrier-hidden "
                        "demos, whose robot arm covers far more than a finger; else a tenth for gray occluders, "
                        "a quarter for coloured boxes)")
    t.add_argument("--erase-independent", action=argparse.BooleanOptionalAction, default=True,
                   help="draw the --erase boxes for each frame of a pair on its own, so the task function learns to "
                        "ignore what covers the object (default on; --no-erase-independent: alike in both frames)")
    t.add_argument("--seed", type=int, default=0, help="seed for initialisation, shuffling, held-out choice")
    t.add_argument("--time-budget", type=float, default=150.0, metavar="SECONDS",
                   help="stop optimising after this many seconds (default 150; 0: no limit)")
    t.add_argument("--holdout", type=int, default=2, help="demos held out for diagnostics (default 2; 0: none)")
    t.add_argument("--eval-demos", nargs="+", default=[], metavar="DEMO",
                   help="explicit held-out demos (then --holdout is ignored)")
    t.add_argument("--resume", type=Path, default=None, metavar="MODEL",
                   help="continue training MODEL: its earlier samples plus the new demos given here")
    t.add_argument("--device", default="auto", help="auto, cpu or cuda[:N] (default auto)")
    t.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    t.add_argument("--cache-dir", type=Path, default=None,
                   help="preprocessed-frame cache (default $EYEHAND_CACHE/prep or ~/.cache/eyehand/prep)")
    t.add_argument("--no-probe", dest="probe", action="store_false",
                   help="skip the robot probe (reward of 1 cm moves of the robot-carried object, incl. the depth cue)")
    t.add_argument("--no-field", dest="field", action="store_false",
                   help="skip the field check (the reward of the robot-carried object on a grid of places around the "
                        "goal: where the optimum lies)")
    t.add_argument("--no-progress-bar", dest="progress_bar", action="store_false", help="no tqdm bar")
    t.add_argument("--json", action="store_true", help="print a JSON summary on stdout at the end")


def settings_from_args(args: argparse.Namespace):
    from tools.train.trainer import TrainSettings

    fields = dict(
        task=args.task, d=args.d, size=args.size, colour=args.colour, crop=args.crop, crop_box=args.crop_box, focus=args.focus,
        gap=args.gap, input=args.input, objective=args.objective, antisymmetric=args.antisymmetric, progress=args.progress,
        progress_gaps=args.progress_gaps, progress_weight=args.progress_weight, cross_demo=args.cross_demo, tau=args.tau,
        goal_peak=args.goal_peak, goal_frames=args.goal_frames, goal_reach=args.goal_reach, goal_reach_far=args.goal_reach_far, goal_scale=args.goal_scale,
        goal_ratio=args.goal_ratio, goal_gone=args.goal_gone, goal_behind=args.goal_behind, away=args.away,
        away_reach=args.away_reach, away_gone=args.away_gone, head=args.head,
        sigma0_sq=args.sigma0_sq, confidence=args.confidence, epochs=args.epochs, batch_size=args.batch_size,
        regulariser_share=args.regulariser_share,
        lr=args.lr, weight_decay=args.weight_decay, dropout=args.dropout, noise_floor=args.noise_floor, shift=args.shift, erase=args.erase, erase_independent=args.erase_independent,
        erase_size=args.erase_size,
        seed=args.seed, time_budget=args.time_budget or None, holdout=args.holdout,
        eval_demos=[str(p) for p in args.eval_demos], resume=args.resume, device=args.device,
        threads=args.threads, cache_dir=args.cache_dir, progress_bar=args.progress_bar, probe=args.probe, field=args.field,
    )
    if args.ensemble is not None:
        fields["ensemble"] = args.ensemble
    if args.resume:
        # With --resume, input and objective settings come from the model; only options the
        # user changed from their defaults are passed on (and checked against the model).
        for name, info in TrainSettings.model_fields.items():
            if name in fields and name not in ("resume", "eval_demos") and fields[name] == info.default:
                fields.pop(name)
    return TrainSettings(**fields)


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from services.reward.model import ModelFileError
    from tools.train.dataset import DemoError
    from tools.train.trainer import TrainError, summary_json, train

    if not args.demos and not args.resume:
        print("eyehand train: give demo videos or folders (or --resume MODEL)", file=sys.stderr)
        return 2
    try:
        settings = settings_from_args(args)
        result = train(args.demos, args.out, settings)
    except ValidationError as e:
        print(f"eyehand train: invalid settings: {e}", file=sys.stderr)
        return 2
    except (DemoError, TrainError, ModelFileError) as e:
        print(f"eyehand train: {e}", file=sys.stderr)
        return 1
    print(f"model: {result.model_path}\nmetadata: {result.sidecar_path}\ncurve: {result.curve_path}", file=sys.stderr)
    if args.json:
        print(summary_json(result))
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="python -m tools.train.cli")
    add_arguments(p)
    sys.exit(run(p.parse_args()))
