"""Figures of the survival study (``studies.survival``), drawn from its ``survival.json``:
the survival curves (the share of outage starts survived against the outage's length, per
size, both controllers), a month x start-hour heat map of the mean resilience hours, and
the share of a 3-day outage survived against the system's cost."""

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

CURVE_STYLES: dict[str, tuple[str, str]] = {
    "p_fridge_served": ("-", "fridge served"),
    "p_food_safe_usda": ("--", "food safe (USDA)"),
    "p_food_safe_cdc": (":", "food safe (CDC)"),
}
"""Line style and label of each curve; the colour is the controller's."""

_WIDTH = {"p_fridge_served": (4.0, 0.35), "p_food_safe_usda": (1.8, 1.0),
          "p_food_safe_cdc": (1.5, 1.0)}
"""Line width and opacity of each curve in the curves' panels: curves that coincide (all at
100 %) stay visible, the dashes and dots on the pale band of the fridge's."""

FIGURES = ("survival_curves.png", "resilience_by_month_hour.png", "survival_vs_cost.png")
"""The files :func:`survival_figures` writes."""


def _pct(values: Sequence[float | None]) -> np.ndarray:
    return np.array([np.nan if v is None else 100.0 * v for v in values], dtype=float)


def _grid(n: int, max_cols: int = 3) -> tuple[int, int]:
    cols = min(n, max_cols)
    return -(-n // cols), cols


def survival_curves(curves: Sequence[Mapping[str, Any]], sizes: Sequence[Mapping[str, Any]],
                    controllers: Sequence[str], path: Path) -> None:
    """One panel per size: the share of outage starts survived [%] against the outage's
    length [h], one colour per controller, one line style per criterion (fridge served,
    food safe by USDA and by CDC)."""
    rows, cols = _grid(len(sizes))
    fig, axes = plt.subplots(rows, cols, squeeze=False, sharex=True, sharey=True,
                             layout="constrained", figsize=(1.0 + 4.2 * cols, 1.3 + 3.0 * rows))
    max_h = max((c["duration_h"] for c in curves), default=24)
    ticks = np.arange(0, max_h + 1, 24 if max_h > 48 else (6 if max_h > 12 else 1))
    for ax, size in zip(axes.flat, sizes, strict=False):
        for i, controller in enumerate(controllers):
            pts = [c for c in curves if c["size"] == size["size"]
                   and c["controller"] == controller]
            d = [c["duration_h"] for c in pts]
            for metric, (style, _label) in CURVE_STYLES.items():
                lw, alpha = _WIDTH[metric]
                ax.plot(d, _pct([c[metric] for c in pts]), style, color=f"C{i}", lw=lw,
                        alpha=alpha)
        n = next((c["n_starts"] for c in curves if c["size"] == size["size"]), 0)
        ax.set_title(f"size {size['size']} (${size['cost_usd']:.0f}), {n} starts",
                     fontsize=10)
        ax.set_xticks(ticks)
        ax.set_xlim(0, max_h)
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(sizes):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("outage length [h]")
    for ax in axes[:, 0]:
        ax.set_ylabel("starts survived [%]")
    handles = [plt.Line2D([], [], color=f"C{i}", lw=2, label=c)
               for i, c in enumerate(controllers)]
    handles += [plt.Line2D([], [], color="0.3", ls=style, lw=_WIDTH[m][0],
                           alpha=_WIDTH[m][1], label=label)
                for m, (style, label) in CURVE_STYLES.items()]
    fig.suptitle("Will the food survive? Share of outage starts survived by outage length",
                 fontsize=11)
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles),
               frameon=False, fontsize=9)
    _save(fig, path)


def month_hour_heatmap(cells: Sequence[Mapping[str, Any]], sizes: Sequence[str],
                       controllers: Sequence[str], max_h: float, path: Path) -> None:
    """One row of panels per size, one panel per controller (and, with two or more, the
    last controller's minus the first's): start month (rows) by start hour (columns, local
    time), coloured by the mean resilience hours [h] of those starts (time to the first
    fridge step not served, censored at ``max_h`` [h]); blank: no start there."""
    hours = sorted({c["start_hour"] for c in cells}) or [0]
    diff = len(controllers) >= 2
    ncols = len(controllers) + diff
    width = max(8.0, 1.6 + ncols * (1.4 + 0.32 * len(hours)))
    fig, axes = plt.subplots(len(sizes), ncols, squeeze=False, layout="constrained",
                             figsize=(width, 0.9 + 3.1 * len(sizes)))
    annotate = len(hours) <= 12
    grids: dict[tuple[str, str], np.ndarray] = {}
    for size in sizes:
        for controller in controllers:
            grid = np.full((12, len(hours)), np.nan)
            for c in cells:
                if c["size"] == size and c["controller"] == controller:
                    grid[c["month"] - 1, hours.index(c["start_hour"])] = c["resilience_h_mean"]
            grids[size, controller] = grid
    image = delta = None
    lim = 1.0
    if diff:
        lim = max([1.0] + [float(np.nanmax(np.abs(d))) for s in sizes
                           if np.isfinite(d := grids[s, controllers[-1]]
                                          - grids[s, controllers[0]]).any()])
    for r, size in enumerate(sizes):
        panels = [(c, grids[size, c]) for c in controllers]
        if diff:
            panels.append((f"{controllers[-1]} - {controllers[0]}",
                           grids[size, controllers[-1]] - grids[size, controllers[0]]))
        for k, (title, grid) in enumerate(panels):
            ax = axes[r][k]
            is_diff = diff and k == len(controllers)
            shown = ax.imshow(grid, aspect="auto", cmap="RdBu" if is_diff else "viridis",
                              vmin=-lim if is_diff else 0, vmax=lim if is_diff else max_h)
            if is_diff:
                delta = shown
            else:
                image = shown
            if annotate:
                for (i, j), v in np.ndenumerate(grid):
                    if np.isfinite(v):
                        dark = (not is_diff) and v < 0.6 * max_h
                        ax.text(j, i, f"{v:.0f}", ha="center", va="center", fontsize=7,
                                color="white" if dark else "black")
            ax.set_xticks(range(len(hours)), [f"{h:02d}" for h in hours], fontsize=7)
            ax.set_yticks(range(12), _MONTHS, fontsize=7)
            ax.set_title(f"{size}: {title}", fontsize=9)
            if r == len(sizes) - 1:
                ax.set_xlabel("start hour (local)", fontsize=8)
    if image is not None:
        fig.colorbar(image, ax=axes[:, :len(controllers)].ravel().tolist(), location="bottom",
                     shrink=0.8, aspect=40, label="mean resilience hours [h]")
    if delta is not None:
        fig.colorbar(delta, ax=axes[:, -1].tolist(), location="bottom", shrink=0.9,
                     aspect=20, label=f"{controllers[-1]} - {controllers[0]} [h]")
    fig.suptitle(f"Mean resilience hours by start month and hour\n(hours the fridge is served "
                 f"from the outage's start, at most {max_h:g} h)", fontsize=11)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def survival_vs_cost(curves: Sequence[Mapping[str, Any]], sizes: Sequence[Mapping[str, Any]],
                     controllers: Sequence[str], duration_h: int, path: Path) -> None:
    """The share of outages of ``duration_h`` [h] survived [%] against the system's cost
    [USD], one colour per controller, one line style per criterion, each point named by its
    size."""
    fig, ax = plt.subplots(figsize=(8, 5))
    by_cost = sorted(sizes, key=lambda s: (s["cost_usd"], s["size"]))
    markers = {"p_fridge_served": "o", "p_food_safe_usda": "s", "p_food_safe_cdc": "^"}
    for i, controller in enumerate(controllers):
        at = {c["size"]: c for c in curves
              if c["controller"] == controller and c["duration_h"] == duration_h}
        pts = [s for s in by_cost if s["size"] in at]
        if not pts:
            continue
        cost = [s["cost_usd"] for s in pts]
        for metric, (style, label) in CURVE_STYLES.items():
            ax.plot(cost, _pct([at[s["size"]][metric] for s in pts]), style,
                    marker=markers[metric], color=f"C{i}", label=f"{controller}: {label}")
    ax.set_xlabel("system cost [USD]")
    if by_cost:  # each size named above its cost (sizes of one cost share a tick)
        named: dict[float, list[str]] = {}
        for s in by_cost:
            named.setdefault(s["cost_usd"], []).append(s["size"])
        top = ax.secondary_xaxis("top")
        top.set_xticks(list(named), ["/".join(v) for v in named.values()], fontsize=8)
        top.set_xlabel("size", fontsize=8)
    ax.set_ylabel(f"starts survived, {duration_h} h outage [%]")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    if ax.lines:
        ax.legend(fontsize=8, loc="lower right")
    days = f"{duration_h / 24:g}-day" if duration_h % 24 == 0 else f"{duration_h}-h"
    ax.set_title(f"A {days} outage survived against system cost (every start of the year)")
    save_figure(fig, path)


def survival_figures(out: Path, summary: Mapping[str, Any]) -> list[str]:
    """The three figures of :data:`FIGURES` in ``out``, from ``survival.json``'s content;
    the cost figure at 72 h (3 days), or at the study's longest outage when shorter.
    Returns the names written."""
    study = summary["study"]
    sizes, controllers = study["sizes"], study["controllers"]
    survival_curves(summary["curves"], sizes, controllers, out / FIGURES[0])
    month_hour_heatmap(summary["by_month_hour"], [s["size"] for s in sizes], controllers,
                       study["max_h"], out / FIGURES[1])
    survival_vs_cost(summary["curves"], sizes, controllers, min(72, study["max_h"]),
                     out / FIGURES[2])
    return list(FIGURES)


def _save(fig: plt.Figure, path: Path) -> None:
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
