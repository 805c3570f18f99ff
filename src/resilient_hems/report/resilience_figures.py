"""Figures of a year of outage windows (``studies.resilience``), drawn from its summary:
resiliency against cost per controller, and the share of windows served by start month for
every size."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from resilient_hems.report.figures import save_figure

_MONTHS = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")



def resiliency_vs_cost(table: Sequence[Mapping[str, Any]], controllers: Sequence[str],
                       path: Path) -> None:
    """Share of windows with the fridge served throughout (solid) and within tolerance
    (dashed) [%] against the system's cost [USD], one colour per controller, each point
    named by its size."""
    fig, ax = plt.subplots(figsize=(8, 5))
    for i, controller in enumerate(controllers):
        pts = sorted((e for e in table if e["controller"] == controller
                      and e["fridge_ok"] is not None), key=lambda e: (e["cost_usd"], e["size"]))
        if not pts:
            continue
        color = f"C{i}"
        cost = [e["cost_usd"] for e in pts]
        ax.plot(cost, [100 * e["fridge_ok"] for e in pts], "o-", color=color,
                label=f"{controller}: served throughout")
        ax.plot(cost, [100 * e["fridge_ok_tol"] for e in pts], "s--", color=color, alpha=0.6,
                label=f"{controller}: within tolerance")
        for e in pts:
            ax.annotate(e["size"], (e["cost_usd"], 100 * e["fridge_ok"]), fontsize=7,
                        textcoords="offset points", xytext=(3, 3), color=color)
    ax.set_xlabel("system cost [USD]")
    ax.set_ylabel("outage windows with the fridge served [%]")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    if ax.lines:  # none when no window ran
        ax.legend(fontsize=8, loc="lower right")
    ax.set_title("Resiliency against cost (every outage start in the year)")
    save_figure(fig, path)


def month_size_heatmap(by_month: Mapping[str, Mapping[str, Mapping[str, float | None]]],
                       sizes: Sequence[str], controllers: Sequence[str], path: Path) -> None:
    """One panel per controller: sizes (rows) by start month (columns), coloured by the
    share of that month's windows with the fridge served throughout [%]; blank: none ran."""
    # constrained layout places the shared colour bar and the title, which tight_layout
    # cannot
    fig, axes = plt.subplots(1, len(controllers), squeeze=False, layout="constrained",
                             figsize=(1.5 + 5.5 * len(controllers), 1.6 + 0.4 * len(sizes)))
    image = None
    for ax, controller in zip(axes[0], controllers, strict=True):
        grid = np.array([[np.nan if (v := by_month[controller][s][str(m)]) is None else 100 * v
                          for m in range(1, 13)] for s in sizes], dtype=float)
        image = ax.imshow(grid, vmin=0, vmax=100, cmap="RdYlGn", aspect="auto")
        for (r, c), v in np.ndenumerate(grid):
            if np.isfinite(v):
                ax.text(c, r, f"{v:.0f}", ha="center", va="center", fontsize=6)
        ax.set_xticks(range(12), _MONTHS, fontsize=7)
        ax.set_yticks(range(len(sizes)), sizes, fontsize=7)
        ax.set_title(f"controller: {controller}", fontsize=10)
        ax.set_xlabel("month of the outage's start")
    axes[0][0].set_ylabel("size")
    if image is not None:
        fig.colorbar(image, ax=axes[0].tolist(), label="windows served [%]", shrink=0.9)
    fig.suptitle("Share of outage windows with the fridge served, by start month")
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def resilience_figures(out: Path, table: Sequence[Mapping[str, Any]],
                       by_month: Mapping[str, Mapping[str, Mapping[str, float | None]]],
                       sizes: Sequence[str], controllers: Sequence[str]) -> None:
    """``resiliency_vs_cost.png`` and ``served_by_month.png`` in ``out``."""
    resiliency_vs_cost(table, controllers, out / "resiliency_vs_cost.png")
    month_size_heatmap(by_month, sizes, controllers, out / "served_by_month.png")
