"""Statistics of a row's trials (results.json dicts): successes, errors, why trials fell short, servo
cost, and a demo count's successes over independent demo draws.

Pure: numbers in, numbers (or short strings) out; the report's tables are made from these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class RowStats:
    n: int
    px: int
    cm1: int
    cm2: int
    px_ok_mean: float | None  # pixel error over pixel successes (the paper's "mean error")
    px_ok_std: float | None
    px_mean: float | None  # over all measured trials
    px_std: float | None
    cm_mean: float | None
    cm_std: float | None
    steps: float
    j0_time_s: float
    wall_s: float
    errors: int  # trials that ended in an error or timeout
    stop_reasons: dict[str, int] = field(default_factory=dict)


def failure_kinds(trials: list[dict]) -> dict[str, int]:
    """Why trials fell short, from what the simulator measured (the report's 'what limits it')."""
    kinds: dict[str, int] = {}

    def add(k: str) -> None:
        kinds[k] = kinds.get(k, 0) + 1

    for t in trials:
        if not t["ok"]:
            add(f"error ({t['stop_reason']})")
        elif t["success_px"] and not t["success_3d"]:
            add("depth: within 20 px but not within 1 cm")
        elif t["success_px"]:
            continue
        elif t["stop_reason"] == "features_lost":
            add("blobs lost (occlusion or out of view)")
        elif t["stop_reason"] == "lost_view":
            add("object left a view (back at the best pose)")
        elif t["stop_reason"] == "local_optimum":
            add("a false optimum of the task function (its goal gap said so)")
        elif t["stop_reason"] == "max_steps":
            add("out of steps")
        else:
            add(f"stopped short ({t['stop_reason']})")
    return kinds


def _mean_std(xs: list[float]) -> tuple[float | None, float | None]:
    if not xs:
        return None, None
    m = sum(xs) / len(xs)
    return m, math.sqrt(sum((x - m) ** 2 for x in xs) / len(xs))


@dataclass
class DrawStats:
    """One demo count's successes over independent demo draws (one row per draw): mean and std over
    the draws and the worst draw, for pixel successes and 3D within 2 cm."""

    draws: int
    n: int  # trials per draw (the most of any draw)
    px_mean: float
    px_std: float
    px_worst: int
    cm2_mean: float
    cm2_std: float
    cm2_worst: int


def draw_stats(draws: list[RowStats]) -> DrawStats | None:
    """Over the draws that have trials (a partial run leaves some out); None when none has."""
    done = [d for d in draws if d.n]
    if not done:
        return None
    px_m, px_s = _mean_std([float(d.px) for d in done])
    cm_m, cm_s = _mean_std([float(d.cm2) for d in done])
    return DrawStats(draws=len(done), n=max(d.n for d in done), px_mean=px_m, px_std=px_s,
                     px_worst=min(d.px for d in done), cm2_mean=cm_m, cm2_std=cm_s, cm2_worst=min(d.cm2 for d in done))


def row_stats(trials: list[dict]) -> RowStats:
    px_all = [t["pixel_error"] for t in trials if t["pixel_error"] is not None]
    px_ok = [t["pixel_error"] for t in trials if t["success_px"]]
    cm_all = [100 * t["error_3d_m"] for t in trials if t["error_3d_m"] is not None]
    reasons: dict[str, int] = {}
    for t in trials:
        reasons[t["stop_reason"]] = reasons.get(t["stop_reason"], 0) + 1
    n = len(trials)
    return RowStats(n=n, px=sum(t["success_px"] for t in trials), cm1=sum(t["success_3d"] for t in trials),
                    cm2=sum(t["success_3d_2cm"] for t in trials), px_ok_mean=_mean_std(px_ok)[0],
                    px_ok_std=_mean_std(px_ok)[1], px_mean=_mean_std(px_all)[0], px_std=_mean_std(px_all)[1],
                    cm_mean=_mean_std(cm_all)[0], cm_std=_mean_std(cm_all)[1],
                    steps=sum(t["steps"] for t in trials) / max(n, 1), j0_time_s=sum(t["j0_time_s"] for t in trials) / max(n, 1),
                    wall_s=sum(t["wall_s"] for t in trials) / max(n, 1), errors=sum(not t["ok"] for t in trials),
                    stop_reasons=reasons)


PROBE_ORDER = ("j0", "warm", "reprobe", "check", "escape")


def probe_split(trials: list[dict]) -> str:
    """Mean probe moves per trial by purpose (j0, warm, reprobe, check, escape): where J0 time goes.
    '-' for trials recorded before the controller reported them."""
    kinds = [t.get("probe_kinds") for t in trials]
    if not trials or not any(kinds):
        return "-"
    total: dict[str, int] = {}
    for k in kinds:
        for name, n in (k or {}).items():
            total[name] = total.get(name, 0) + n
    order = sorted(total, key=lambda k: (PROBE_ORDER.index(k) if k in PROBE_ORDER else len(PROBE_ORDER), k))
    return ", ".join(f"{k} {total[k] / len(trials):.1f}" for k in order)


def servo_cost(trials: list[dict]) -> list[str]:
    """What a row's servo cost and claimed: median robot moves of the successes, median probes and J0
    robot time, and the `converged` stops (how many of them ended 20 px or more from the goal)."""
    def med(xs: list[float]) -> float | None:
        xs = sorted(xs)
        return None if not xs else (xs[len(xs) // 2] + xs[(len(xs) - 1) // 2]) / 2

    ok_moves = med([t["moves"] for t in trials if t["success_px"]])
    probes, j0 = med([t["j0_moves"] for t in trials]), med([t["j0_time_s"] for t in trials])
    conv, false = converged_stops(trials)
    return ["-" if ok_moves is None else f"{ok_moves:.0f}", "-" if probes is None else f"{probes:.0f}",
            "-" if j0 is None else f"{j0:.1f}", f"{conv}/{len(trials)} ({false} false)"]


def converged_stops(trials: list[dict]) -> tuple[int, int]:
    """(trials that stopped `converged`, those of them 20 px or more from the goal: false claims)."""
    conv = [t for t in trials if t["stop_reason"] == "converged"]
    return len(conv), sum(not t["success_px"] for t in conv)
