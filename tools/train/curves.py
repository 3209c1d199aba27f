"""Learning-curve PNG, the paper's Fig. 6: training cost per epoch (and held-out ranking)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402


def plot_learning_curve(
    history: list[dict], path: str | Path, objective: str, bound: float | None = None, title: str = ""
) -> Path:
    """history rows: {"epoch", "cost", "train_rank", "holdout_rank"}; cost as the objective reports it
    (paper: mean ll, maximised, bound drawn; ranking: mean loss, minimised)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    epochs = [h["epoch"] for h in history]
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    ax.plot(epochs, [h["cost"] for h in history], "o-", color="tab:red", ms=3, label="training cost")
    if bound is not None:
        ax.axhline(bound, color="k", ls="--", lw=1, label=f"upper bound {bound:.1f}")
    ax.set_xlabel("epoch")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("average cost (maximised)" if objective == "paper" else "average loss (minimised)")
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ranks = [(h["epoch"], h.get("holdout_rank")) for h in history if h.get("holdout_rank") is not None]
    if ranks:
        ax2.plot(*zip(*ranks, strict=True), "s-", color="tab:blue", ms=3, label="held-out R+>R-")
    tr = [(h["epoch"], h.get("train_rank")) for h in history if h.get("train_rank") is not None]
    if tr:
        ax2.plot(*zip(*tr, strict=True), ":", color="tab:blue", label="train R+>R-")
    ax2.set_ylim(0, 1.02)
    ax2.set_ylabel("ranking share")
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], loc="lower right", fontsize=8)
    ax.set_title(title or f"learning curve ({objective})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
