"""`eyehand eval --compare`: earlier runs side by side, one line per table entry, and a summary per run.

Recipes are compared by running the same plan once per recipe (``--train-args``, ``--servo-args``)
into separate output folders; this reads their results.json files and prints one markdown table with
every entry's successes and servo cost, then each run's mean and worst entry over the entries it
has (over demo draws, when the plan is Table III's draws). Pure apart from reading the files.
"""

from __future__ import annotations

from pathlib import Path

from tools.eval.stats import converged_stops, probe_split, row_stats, servo_cost

HEADER = ("run", "entry", "within 2 cm", "within 1 cm", "< 20 px", "converged (false)", "median moves, successes",
          "median probe moves", "median J0 robot time", "probe moves a trial by purpose")


class CompareError(ValueError):
    """A run to compare cannot be read; names the folder and the reason."""


def parse_run(text: str) -> tuple[str, Path]:
    """LABEL=DIR, or DIR (labelled by its folder name)."""
    label, sep, path = text.partition("=")
    if not sep:
        return Path(text).name or text, Path(text)
    if not label or not path:
        raise CompareError(f"run {text!r} is invalid: use LABEL=DIR or DIR")
    return label, Path(path)


def load_run(path: Path) -> dict:
    from tools.eval.report import load_results

    file = path / "results.json"
    if not file.is_file():
        raise CompareError(f"{file} does not exist: name an `eyehand eval --out` folder")
    try:
        return load_results(file)
    except (OSError, ValueError, KeyError) as e:
        raise CompareError(f"{file} cannot be read: {e}") from e


def entries(results: dict) -> list[tuple[str, list[dict]]]:
    """(label, trials) per plan row with trials, in plan order, under the label of the first table entry
    naming it."""
    by_row: dict[str, list[dict]] = {}
    for t in results.get("trials", []):
        by_row.setdefault(t["row"], []).append(t)
    out, seen = [], set()
    for table in results.get("plan", {}).get("tables", {}).values():
        for e in table:
            if by_row.get(e["row"]) and e["row"] not in seen:  # a row shared by tables: under its first label
                seen.add(e["row"])
                out.append((e["label"], by_row[e["row"]]))
    return out


def compare(runs: list[tuple[str, dict]]) -> str:
    """The markdown comparison of runs given as (label, results)."""
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    summary = ["| run | commit | entries | within 2 cm, mean (worst) | within 1 cm, mean (worst) | < 20 px, mean (worst) |",
               "|---|---|---|---|---|---|"]
    for label, results in runs:
        rows = entries(results)
        if not rows:
            raise CompareError(f"run {label!r} has no trials")
        counts = []
        for i, (entry, trials) in enumerate(rows):
            s = row_stats(trials)
            moves, probes, j0, _ = servo_cost(trials)
            conv, false = converged_stops(trials)
            lines.append(f"| {label if i == 0 else ''} | {entry} | {s.cm2}/{s.n} | {s.cm1}/{s.n} | {s.px}/{s.n} | "
                         f"{conv} ({false}) | {moves} | {probes} | {j0} s | {probe_split(trials)} |")
            counts.append((s.cm2, s.cm1, s.px))
        code = results.get("code", {})
        commit = (code.get("commit") or "?")[:7] + (" + local changes" if code.get("local_changes") else "")

        cells = [f"{sum(xs) / len(xs):.1f} ({min(xs)})" for xs in zip(*counts, strict=True)]
        summary.append(f"| {label} | {commit} | {len(rows)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n\n" + "\n".join(summary) + "\n"
