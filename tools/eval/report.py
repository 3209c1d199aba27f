"""The report: tables beside the paper's numbers (Table III also per demo count over its demo draws),
the issue's targets met or missed, figures; made from results.json alone.

`build_tables(results)` is pure (numbers in, rows of strings out), so a test can check them
against the raw trials; `build_document` puts tables, text and figures into one list of blocks,
which `render_markdown` and `render_html` each render once, so the two formats cannot drift.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from schemas.tasks import ERROR_IMAGE_SIZE, SUCCESS_3D_LOOSE_M, SUCCESS_3D_M, SUCCESS_PX
from tools.eval import paper
from tools.eval.document import Block, Figure, Image, Table, render_html, render_markdown
from tools.eval.stats import (
    DrawStats,
    RowStats,
    draw_stats,
    failure_kinds,
    probe_split,
    row_stats,
    servo_cost,
)

TABLE_TITLES = {
    "I": "Table I: tasks (paper: 11 demos each)",
    "II": "Table II: variations of stack_blocks (model trained on the plain scene)",
    "III": "Table III: more demos (plug_in, as the paper, and stack_blocks), each count on independent demo draws",
    "III-draws": "Table III over demo draws: successes per demo count, mean ± std over draws and the worst draw",
    "ablation": "Ablation: the recipe with one change from the paper switched back per row (stack_blocks)",
    "cameras": "One versus two cameras (stack_blocks)",
    "demo": "eyehand demo: the learned task function and the engineered baseline from the same seeded starts",
}


def _pm(m: float | None, s: float | None, digits: int = 1) -> str:
    return "-" if m is None else f"{m:.{digits}f}±{s:.{digits}f}"


def _minutes(seconds: float | None) -> str:
    return "-" if seconds is None else f"{seconds / 60:.1f} min"


def _paper_pm(m: float | None, s: float | None) -> str:
    return "-" if m is None else f"{m}±{s}"


def _train_s(results: dict, row: dict) -> float | None:
    """Training time (images only) of a row's models, summed over cameras; None for the engineered baseline."""
    ts = [results["models"][m]["train_time_s"] for m in row["model_keys"] if m in results["models"]]
    return sum(t for t in ts if t is not None) if ts else None


def build_tables(results: dict) -> list[Table]:
    by_row = _by_row(results)
    out = []
    for key, entries in results["plan"]["tables"].items():
        header = ["row", "success px<20", "3D<1cm", "3D<2cm", "px error (successes)", "px error (all)", "3D error cm",
                  "avg steps", "J0 time s", "training"]
        if key == "I":
            header += ["paper: training", "paper: successes", "paper: mean error"]
        elif key == "II":
            header += ["paper: avg steps", "paper: successes", "paper: error"]
        elif key == "III":
            header += ["paper: training", "paper: successes", "paper: mean error"]
        rows, keys = [], []
        for e in entries:
            row = results["plan"]["rows"][e["row"]]
            st = row_stats(by_row.get(e["row"], []))
            n = st.n
            cells = [e["label"], f"{st.px}/{n}", f"{st.cm1}/{n}", f"{st.cm2}/{n}", _pm(st.px_ok_mean, st.px_ok_std),
                     _pm(st.px_mean, st.px_std), _pm(st.cm_mean, st.cm_std), f"{st.steps:.0f}", f"{st.j0_time_s:.1f}",
                     _minutes(_train_s(results, row))]
            p = e.get("paper")
            if key == "I" and p in paper.TABLE_I:
                tm, ok, m, s = paper.TABLE_I[p]
                cells += [f"{tm} min", f"{ok}/10", _paper_pm(m, s)]
            elif key == "II" and p in paper.TABLE_II:
                steps, ok, m, s = paper.TABLE_II[p]
                cells += [str(steps), f"{ok}/10", _paper_pm(m, s)]
            elif key == "III" and p is not None and int(p) in paper.TABLE_III:
                tm, ok, m, s = paper.TABLE_III[int(p)]
                cells += [f"{tm} min", f"{ok}/10", _paper_pm(m, s)]
            elif key in ("I", "II", "III"):
                cells += ["", "", ""]
            if st.errors:
                cells[0] += f" ({st.errors} errors)"
            rows.append(cells)
            keys.append(e["row"])
        out.append(Table(key, TABLE_TITLES.get(key, key), header, rows, keys))
        if key == "III":
            out.append(draws_table(results, by_row))
    # Every row once: how the trials ended, what limited them, what they cost.
    rows, keys = [], []
    first_entry: dict[str, dict] = {}
    for es in results["plan"]["tables"].values():
        for e in es:
            first_entry.setdefault(e["row"], e)
    labels = [r["label"] for r in results["plan"]["rows"].values()]
    for rk, row in results["plan"]["rows"].items():
        mine = by_row.get(rk, [])
        label = row["label"]
        if labels.count(label) > 1 and rk in first_entry:  # ablation rows share task, method and demo count
            label += f" ({first_entry[rk]['table']}: {first_entry[rk]['label']})"
        st = row_stats(mine)
        info = [results["models"].get(m, {}) for m in row["model_keys"]]
        rank = ", ".join(f"{i['rank_share']:.2f} ({i.get('epochs')} epochs{', time budget hit' if i.get('stopped_by_time_budget') else ''})"
                         for i in info if i.get("rank_share") is not None) or "-"
        stops = ", ".join(f"{k} {v}" for k, v in sorted(st.stop_reasons.items()))
        fell_back = sum(t.get("fallback_after") is not None for t in mine)
        if fell_back:
            stops += f" ({fell_back} on the reward after the potential stalled)"
        rows.append([label, stops,
                     ", ".join(f"{k}: {v}" for k, v in failure_kinds(mine).items()) or "-",
                     f"{sum(t['moves'] for t in mine) / max(st.n, 1):.0f}", *servo_cost(mine), probe_split(mine),
                     f"{st.wall_s:.1f}", rank,
                     row["step"]])
        keys.append(rk)
    out.append(Table("details", "Details per row: how trials ended and what limited them", [
        "row", "stop reasons", "short of success (px and 1 cm)", "avg moves", "median moves (successes)",
        "median probes", "median J0 s", "converged (false: >= 20 px)", "probes per trial by purpose", "wall s/trial",
        "training rank share (epochs)",
        "step"], rows, keys))
    return out


def _by_row(results: dict) -> dict[str, list[dict]]:
    by_row: dict[str, list[dict]] = {}
    for t in results["trials"]:
        by_row.setdefault(t["row"], []).append(t)
    return by_row


def _find(results: dict, table: str, pred, by_row: dict[str, list[dict]] | None = None) -> list[tuple[dict, RowStats]]:
    by_row = _by_row(results) if by_row is None else by_row
    found = []
    for e in results["plan"]["tables"].get(table, []):
        row = results["plan"]["rows"][e["row"]]
        if pred(row, e):
            found.append((e, row_stats(by_row.get(e["row"], []))))
    return found


def _count(row: dict) -> int | None:
    return row["models"][0]["count"] if row.get("models") else None


def draw_groups(results: dict, by_row: dict[str, list[dict]] | None = None) -> dict[tuple[str, str, int], dict]:
    """Table III's rows by (task, method, demo count), in plan order: each group's per-draw statistics
    and the paper's key (plug_in rows only)."""
    by_row = _by_row(results) if by_row is None else by_row
    groups: dict[tuple[str, str, int], dict] = {}
    for e, st in _find(results, "III", lambda r, e: bool(r.get("models")), by_row):
        row = results["plan"]["rows"][e["row"]]
        g = groups.setdefault((row["task"], row["method"], _count(row)), {"draws": [], "paper": e.get("paper")})
        g["draws"].append(st)
    return groups


def _of(m: float, s: float, n: int) -> str:
    return f"{m:.1f}±{s:.1f}/{n}"


def draws_table(results: dict, by_row: dict[str, list[dict]] | None = None) -> Table:
    """Table III per demo count: successes within 20 px and within 2 cm as mean ± std over the demo
    draws with the worst draw beside each, and the paper's count (plug_in)."""
    rows, keys = [], []
    for (task, method, count), g in draw_groups(results, by_row).items():
        ds = draw_stats(g["draws"])
        p = g["paper"]
        theirs = f"{paper.TABLE_III[int(p)][1]}/10" if p is not None and int(p) in paper.TABLE_III else ""
        if ds is None:
            cells = ["-"] * 5
        else:
            cells = [str(ds.draws), _of(ds.px_mean, ds.px_std, ds.n), f"{ds.px_worst}/{ds.n}",
                     _of(ds.cm2_mean, ds.cm2_std, ds.n), f"{ds.cm2_worst}/{ds.n}"]
        rows.append([f"{task}: {method}, {count} demos", *cells, theirs])
        keys.append(f"{task}:{method}:{count}")
    header = ["demo count", "draws", "success px<20", "worst draw px<20", "3D<2cm", "worst draw 3D<2cm",
              "paper: successes"]
    return Table("III-draws", TABLE_TITLES["III-draws"], header, rows, keys)


@dataclass
class TargetCheck:
    """One of the issue's targets on the measured numbers."""

    name: str
    measured: str  # the measured number(s) and the target
    met: bool
    short: str = ""  # by how much it was missed


# The targets: (task, what counts, share of trials); shares, so any trial count works.
RECIPE_TARGETS = (("stack_blocks", "cm2", 0.8), ("plug_in", "px", 0.7))
MEASURES = {"px": "within 20 px", "cm2": "within 2 cm"}
TABLE_III_MEASURE = {"stack_blocks": "cm2", "plug_in": "px"}
"""What Table III's growth is judged on, per task: its recipe target's measure (else pixels)."""


def _recipe_successes(results: dict, by_row: dict, draws: dict, task: str, attr: str) -> tuple[float, int, str] | None:
    """The hand recipe row's successes at the run's demos per model: the mean over Table III's draws
    (`draws`: (task, method, count) -> DrawStats), else Table I's row; None when neither has trials."""
    demos = results.get("settings", {}).get("demos")
    ds = draws.get((task, "hand", demos))
    if ds is not None:
        return getattr(ds, f"{attr}_mean"), ds.n, f"mean over {ds.draws} Table III draw{'s' if ds.draws > 1 else ''}"
    for _e, st in _find(results, "I", lambda r, e: r["task"] == task and r["method"] == "hand"
                        and _count(r) == demos and len(r["cameras"]) == 2, by_row):
        if st.n:
            return float(getattr(st, attr)), st.n, "Table I"
    return None


def check_targets(results: dict) -> list[TargetCheck]:
    """The issue's targets, checked on the measured numbers; rows a partial run lacks are skipped."""
    by_row = _by_row(results)
    draws = {k: ds for k, g in draw_groups(results, by_row).items() if (ds := draw_stats(g["draws"])) is not None}
    demos = results.get("settings", {}).get("demos")
    checks = []
    for task, attr, share in RECIPE_TARGETS:
        got = _recipe_successes(results, by_row, draws, task, attr)
        if got is None:
            continue
        mean, n, source = got
        need = share * n
        name = f"{task}, hand, {demos} demos, 2 cameras"
        checks.append(TargetCheck(name, f"{mean:.1f}/{n} {MEASURES[attr]} ({source}; target at least {need:g}/{n})",
                                  mean >= need - 1e-9, f"{need - mean:.1f} of {n} trials short"))
    for e, st in _find(results, "II", lambda r, e: r["method"] != "engineered", by_row):
        p = paper.TABLE_II.get(e.get("paper") or "")
        if p is None or not st.n:
            continue
        need = p[1] / 10 * st.n
        method = results["plan"]["rows"][e["row"]]["method"]
        checks.append(TargetCheck(f"Table II {e['paper']} ({method})",
                                  f"{st.px}/{st.n} within 20 px (paper {p[1]}/10), {st.cm2}/{st.n} within 2 cm",
                                  st.px >= need - 1e-9, f"{need - st.px:g} pixel successes short of the paper's"))
    by_task: dict[str, list[tuple[int, DrawStats]]] = {}
    for (task, _method, count), ds in draws.items():
        by_task.setdefault(task, []).append((count, ds))
    for task, got in by_task.items():
        if len(got) < 2:
            continue
        got.sort(key=lambda x: x[0])
        attr = TABLE_III_MEASURE.get(task, "px")
        means = [(c, getattr(ds, f"{attr}_mean"), ds.n) for c, ds in got]
        drops = [(a, b, ma - mb) for (a, ma, _), (b, mb, _) in zip(means, means[1:], strict=False) if mb < ma - 1e-9]
        grows = not drops and means[-1][1] > means[0][1] + 1e-9
        short = ("; ".join(f"falls by {d:.1f} from {a} to {b} demos" for a, b, d in drops) if drops
                 else f"flat: {means[-1][1]:.1f} at {means[-1][0]} demos as at {means[0][0]}")
        checks.append(TargetCheck(f"Table III {task}: successes grow with the demo count",
                                  ", ".join(f"{c} demos {m:.1f}/{n}" for c, m, n in means)
                                  + f" {MEASURES[attr]} (mean over draws)", grows, short))
    return checks


def targets(results: dict) -> list[str]:
    """The issue's targets, one line each: the measured number and met / not met."""
    return [f"- {c.name}: {c.measured}: {'met' if c.met else 'not met'}" for c in check_targets(results)]


def misses(results: dict) -> list[str]:
    """Every target missed and by how much."""
    return [f"- {c.name}: {c.short}" for c in check_targets(results) if not c.met]


def _plot_execution(results: dict, row_key: str, path: Path) -> str | None:
    """Fig. 2C per row: accumulated reward and pixel error per move, one success and one failure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trials = [t for t in results["trials"] if t["row"] == row_key and t["curve"]]
    picks = [t for t in (next((t for t in trials if t["success_px"]), None), next((t for t in trials if not t["success_px"]), None)) if t]
    if not picks:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(6.4, 2.2), dpi=80)
    for t in picks:
        moves = [p["move"] for p in t["curve"]]
        style = "-" if t["success_px"] else "--"
        name = f"seed {t['seed']} ({'success' if t['success_px'] else 'failure'})"
        axes[0].plot(moves, [p["accumulated_reward"] for p in t["curve"]], style, label=name)
        axes[1].plot(moves, [p["pixel_error"] if p["pixel_error"] is not None else float("nan") for p in t["curve"]], style,
                     label=name)
    engineered = results["plan"]["rows"][row_key]["controller"] == "engineered"
    axes[0].set_title("accumulated mean feature change (px)" if engineered else "accumulated reward", fontsize=8)
    axes[1].set_title("pixel error", fontsize=8)
    axes[1].axhline(SUCCESS_PX, color="gray", lw=0.5)
    for ax in axes:
        ax.set_xlabel("move", fontsize=7)
        ax.tick_params(labelsize=6)
    axes[1].legend(fontsize=6)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return str(path)


def eval_intro(results: dict) -> list[str]:
    """The paragraphs that say how an `eyehand eval` run was made and what its columns mean."""
    s = results["settings"]
    took = results.get("wall_s", 0.0)
    mach = results.get("machine", {})
    full = _full_estimate_min(mach.get("jobs", 2))
    what = ", ".join(mach[k] for k in ("cpu", "system") if mach.get(k))
    intro = [
        f"Generated by `{results.get('command', 'eyehand eval')}` on {results.get('started', '?')}; "
        f"took {took / 60:.1f} min on {mach.get('cpus', '?')} CPU cores{f' ({what})' if what else ''} "
        f"(demos and training {results.get('prepare_s', 0) / 60:.1f} min, trials {results.get('trials_s', 0) / 60:.1f} min; "
        f"{_cache_text(results)}{_reused_text(results.get('reused_rows', 0))}). The whole report (`eyehand eval`, every table, 10 trials a row) "
        f"is estimated at about {full / 60:.1f} h on this machine with --jobs 2 from an empty cache.",
        f"{len(results['plan']['seeds'])} trials per row (seeds {results['plan']['seeds'][0]}..{results['plan']['seeds'][-1]}, "
        f"the same starts for every row), {s['demos']} demos per model, max {s['max_steps']} servo steps, "
        "lockstep clock, every trial through the real services (robot-sim, camera, reward, controller as separate "
        "processes on a private Zenoh bus).",
        SUCCESS_TEXT,
        "Methods: **paper** = the method as written (objective D + D^2/(2 sigma0^2), plain network, gray whole frames, "
        "camera main only, bare-hand demos, step pinv(J) R_max); **hand** / **tool** = today's recipe on bare-hand / "
        "gripper-tool demos: one task function per camera (main and left) with `eyehand train`'s defaults (the state "
        "input T(a, b) = tanh(g(b) - g(a)), logistic, progress and cross-demo ranking, colour, workspace crop, goal "
        "peak, an ensemble of two goal reaches sharing one model's epochs; object-centred input where the object's and target's colours can be picked out by hue, with occluders "
        "for bare-hand demos; where one is too pale, as plug_in's white socket, demos with their carrier hidden, whole "
        "frames and large occluders, and the sim camera hides the robot alike), gradient step J^T R_max with refine; "
        "**engineered** = colour-blob point-to-point UVS on cameras main and left whose desired views are the last "
        "frames of a gripper-tool demo (no learning). The reference method of Tables II and III, the ablation and the "
        f"camera rows is hand when run. Table III runs each demo count on {s.get('draws', 1)} independent demo "
        f"draw{'s' if s.get('draws', 1) != 1 else ''}.",
    ]
    extra = [f"{what} `{' '.join(s[k])}`" for what, k in (("train", "train_args"), ("controller", "servo_args")) if s.get(k)]
    if extra:
        intro.append("The rows of today's recipe (not the paper's) ran with these options beyond the defaults: "
                     + "; ".join(extra) + ".")
    code = results.get("code")
    if code:
        intro.append(code_line(code))
        if code.get("local_changes"):  # first, where nobody can miss it
            intro.insert(0, LOCAL_CHANGES_WARNING.format(commit=code["commit"][:10]))
    return intro


LOCAL_CHANGES_WARNING = ("**Warning: made from a tree with local changes to commit {commit}.** No commit holds the "
                         "code behind these figures; rerun from a clean checkout before citing them.")


def _cache_text(results: dict) -> str:
    """How much the cache held when the run started: its time is a from-scratch time only when nothing."""
    models, demos = results.get("reused_models"), results.get("reused_demo_sets")
    if models is None:  # results.json of a run before the counts were kept
        return "cached demos and models are not remade"
    if not models and not demos:
        return "from an empty cache: every demo set and model made in this run"
    n_models, n_demos = len(results["models"]), results.get("demo_sets", "?")
    return (f"**not from an empty cache**: {models} of {n_models} models and {demos} of {n_demos} demo sets were "
            "taken from it")


def _reused_text(n: int) -> str:
    return f"; {n} row{'s' if n != 1 else ''} taken as an earlier run of the same code finished them" if n else ""


SUCCESS_TEXT = (f"Success: pixel error under {SUCCESS_PX:g} px in the {ERROR_IMAGE_SIZE}x{ERROR_IMAGE_SIZE} main image "
                "(the paper's criterion, measured exactly from the simulator); 3D: object within "
                f"{100 * SUCCESS_3D_M:g} cm (and {100 * SUCCESS_3D_LOOSE_M:g} cm) of its goal position. Pixel error "
                "(successes) is the paper's 'mean error'; (all) is over every trial. Training is the optimisation time "
                "(images only). The paper's numbers were measured by hand on a real robot; ours are simulation.")


def code_line(code: dict) -> str:
    return (f"Code: commit {code['commit'][:10]}{' with local changes' if code['local_changes'] else ''} "
            f"(scene code {code['scene_code']}, training code {code['train_code']}: the cache keys).")


def build_document(results: dict, out: Path, intro: list[str]) -> list[Block]:
    """The report's blocks from a results dict (results.json); copies the figures it shows into `out`."""
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    tables = build_tables(results)
    # learning curves: copied beside the report (the cache may be elsewhere)
    curves: dict[str, str] = {}
    for mk, info in results["models"].items():
        src = Path(info.get("curve") or "")
        if src.is_file():
            dst = figs / f"curve_{mk}.png"
            shutil.copyfile(src, dst)
            curves[mk] = dst.relative_to(out).as_posix()
    exec_plots = {}
    for rk in results["plan"]["rows"]:
        p = _plot_execution(results, rk, figs / f"exec_{rk}.png")
        if p:
            exec_plots[rk] = Path(p).relative_to(out).as_posix()
    examples: dict[str, list[dict]] = {}
    for t in results["trials"]:
        if t.get("frames"):
            examples.setdefault(t["row"], []).append(t)

    doc = [Block("p", p) for p in intro]
    if results.get("quick"):
        doc.append(Block("p", "**Quick run** (`--quick`): few trials, small demo sets and short training; not the paper's "
                              "protocol."))
    tgt = targets(results)
    if tgt:
        missed = misses(results)
        doc += [Block("h2", "Targets"), Block("list", items=[x.removeprefix("- ") for x in tgt]),
                Block("p", "Misses:" if missed else "Misses: none (every target measured was met).")]
        if missed:
            doc.append(Block("list", items=[x.removeprefix("- ") for x in missed]))
    for t in tables:
        doc += [Block("h2", t.title), Block("table", table=t)]
    doc += field_blocks(results, figs, out)
    if results.get("notes"):
        doc += [Block("h2", "Notes"), Block("list", items=list(results["notes"]))]
    doc += [Block("h2", "Figures"),
            Block("p", "Per row: execution curves (the paper's Fig. 2C: accumulated reward and pixel error per "
                       "move), start and end frames of one success and one failure, and the learning curve of its model.")]
    for t in [t for t in tables if t.key == "details"]:  # every row once
        for label, rk in zip([r[0] for r in t.rows], t.row_keys, strict=True):
            row = results["plan"]["rows"][rk]
            parts = []
            if rk in exec_plots:
                parts.append(Figure("", [Image(exec_plots[rk], f"execution {label}")]))
            for ex in examples.get(rk, []):
                tag = f"{'success' if ex['success_px'] else 'failure'} (seed {ex['seed']}"
                if ex["pixel_error"] is not None and ex["error_3d_m"] is not None:
                    tag += f", {ex['pixel_error']:.1f} px, {100 * ex['error_3d_m']:.1f} cm"
                parts.append(Figure(tag + ")", [Image(_rel(ex["frames"]["start"], out), "start", 120),
                                                Image(_rel(ex["frames"]["end"], out), "end", 120)]))
            for mk in row["model_keys"]:
                if mk in curves:
                    parts.append(Figure("learning curve", [Image(curves[mk], "curve", 320)]))
            if parts:
                doc += [Block("h3", label), Block("figures", figures=parts)]
    return doc


def field_blocks(results: dict, figs: Path, out: Path) -> list[Block]:
    """The field check of each learned row (its models together, on its scene) beside its closed-loop
    success, and a plot of one against the other: does the check predict the loop?"""
    fields = results.get("fields") or {}
    if not fields:
        return []
    by_row = _by_row(results)
    rows, keys, points = [], [], []
    for rk, f in fields.items():
        st = row_stats(by_row.get(rk, []))
        label = results["plan"]["rows"][rk]["label"]
        toward = "-" if f.get("toward_share") is None else f"{f['toward_share']:.2f}"
        rows.append([label, f"{f['max_offset_cm']:.1f}", f"{100 * f['above_goal_share']:.1f}%", toward,
                     f"{st.px}/{st.n}", f"{st.cm2}/{st.n}"])
        keys.append(rk)
        points.append((f["max_offset_cm"], st.cm2 / st.n if st.n else 0.0))
    table = Table("field", "Field check against the closed loop", ["row", "field maximum from goal cm",
                  "places above goal", "1 cm toward beats away", "success px<20", "3D<2cm"], rows, keys)
    blocks = [Block("h2", table.title),
              Block("p", "Each learned row's task functions scored on exact robot renders around the goal (a grid "
                         "within 6 cm and each camera's ray out to 15 cm, R(goal -> place) summed over the cameras), "
                         "before any trial: where the maximum lies, how much of it scores above the goal, and from how "
                         "many seeded starts a 1 cm move toward the goal outscores the same move away."),
              Block("table", table=table)]
    path = figs / "field_vs_loop.png"
    if _plot_field_vs_loop(points, path):
        blocks.append(Block("figures", figures=[Figure("field maximum vs closed-loop success",
                                                       [Image(path.relative_to(out).as_posix(), "field vs loop", 420)])]))
    return blocks


def _plot_field_vs_loop(points: list[tuple[float, float]], path: Path) -> bool:
    if not points:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6))
    ax.scatter([p[0] for p in points], [100 * p[1] for p in points], s=40)
    ax.set(xlabel="field maximum from the goal (cm)", ylabel="trials within 2 cm (%)", ylim=(-5, 105))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def write_report(results: dict, out: Path, title: str = "eyehand evaluation report",
                 intro: list[str] | None = None) -> dict[str, Path]:
    """Write report.md and report.html (and figures) into `out` from a results dict (results.json).
    `intro`: the opening paragraphs (default: eval's, which say how the run was made)."""
    out = Path(out)
    blocks = build_document(results, out, eval_intro(results) if intro is None else intro)
    (out / "report.md").write_text(render_markdown(title, blocks))
    (out / "report.html").write_text(render_html(title, blocks))
    return {"md": out / "report.md", "html": out / "report.html"}


def _full_estimate_min(jobs: int) -> float:
    from tools.eval.artifacts import estimate_s
    from tools.eval.plan import PlanSettings, build_plan

    return sum(estimate_s(build_plan(PlanSettings()), Path("/nonexistent"), jobs).values()) / 60


def _rel(path: str, out: Path) -> str:
    p = Path(path)
    try:
        return p.resolve().relative_to(out.resolve()).as_posix()
    except ValueError:
        return p.as_posix()


def dump_results(results: dict, path: Path) -> None:
    """results.json, compact: one trial per line (diffs stay readable, the file stays small)."""
    head = {k: v for k, v in results.items() if k != "trials"}
    body = json.dumps(head, indent=1)[:-2]
    trials = ",\n".join(json.dumps(t, separators=(",", ":")) for t in results.get("trials", []))
    Path(path).write_text(body + ',\n "trials": [\n' + trials + "\n ]\n}\n")


def load_results(path: Path) -> dict:
    return json.loads(Path(path).read_text())
