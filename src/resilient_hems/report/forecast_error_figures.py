"""Figures of the forecast-error study (``studies.forecast_error``), drawn from its
``curves``: each metric against the PV forecast error, one panel per kind of window, one
colour per controller; and the measured error against the nominal one.

On the x axis, the PV forecast error at 24 h lead [% of the RMS of the true PV]: the
nominal level for the noisy forecaster (a line, its band the min-max over seeds of the
mean over the windows) and the perfect one (a star at 0), the measured error for
persistence (square) and clear sky (triangle), which have no nominal level (one run per
window: no band). Food verdicts are drawn as the share of all the runs judged safe for
good [%] (a failed run, one without a verdict and one "safe so far" count as not safe).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from resilient_hems.report.figures import save_figure

PLOTTED: dict[str, tuple[str, str, float]] = {
    "fridge_violation_h_per_day": ("fridge outside its band", "[h/day]", 1.0),
    "fridge_not_served_h_per_day": ("fridge needing power and not getting it", "[h/day]", 1.0),
    "secondary_not_served_pct": ("secondary demand not served", "[%]", 1.0),
    "food_safe_usda": ("runs with the food safe by the USDA rule", "[%]", 100.0),
    "food_safe_cdc": ("runs with the food safe by the CDC rule", "[%]", 100.0),
}
"""metric -> (what it is, unit, factor from the stored value to the unit)."""

_MARKERS = {"perfect": ("*", 13), "persistence": ("s", 7), "clearsky": ("^", 8)}
_NAMES = {"perfect": "perfect", "persistence": "persistence", "clearsky": "clear sky",
          "noisy": "noisy"}
X_LABEL = "PV forecast error at 24 h lead [% of the true PV's RMS]"


def _points(curves: Sequence[Mapping[str, Any]], window: str, controller: str,
            forecaster: str) -> list[Mapping[str, Any]]:
    pts = [c for c in curves if c["window"] == window and c["controller"] == controller
           and c["forecaster"] == forecaster and c["x"] is not None]
    return sorted(pts, key=lambda c: c["x"])


def metric_figure(curves: Sequence[Mapping[str, Any]], metric: str,
                  controllers: Sequence[str], windows: Mapping[str, str], path: Path) -> None:
    """``metric`` against the forecast error, a panel per kind of window (``windows``:
    kind -> the panel's title), see the module."""
    what, unit, factor = PLOTTED[metric]
    fig, axes = plt.subplots(1, len(windows), squeeze=False, sharey=True,
                             figsize=(1.0 + 5.2 * len(windows), 4.6))
    for ax, window in zip(axes[0], windows, strict=True):
        for i, controller in enumerate(controllers):
            color = f"C{i}"
            noisy = [p for p in _points(curves, window, controller, "noisy")
                     if p["metrics"][metric]["mean"] is not None]
            if noisy:
                x = [p["x"] for p in noisy]
                m = [factor * p["metrics"][metric]["mean"] for p in noisy]
                ax.fill_between(x, [factor * p["metrics"][metric]["lo"] for p in noisy],
                                [factor * p["metrics"][metric]["hi"] for p in noisy],
                                color=color, alpha=0.18, linewidth=0)
                ax.plot(x, m, "o-", color=color,
                        label=f"{controller}: noisy (band: min-max over seeds)")
            for kind, (marker, size) in _MARKERS.items():
                for p in _points(curves, window, controller, kind):
                    y = p["metrics"][metric]["mean"]
                    if y is None:
                        continue
                    ax.plot([p["x"]], [factor * y], marker, color=color, markersize=size,
                            markeredgecolor="black", markeredgewidth=0.6, linestyle="none",
                            label=f"{controller}: {_NAMES[kind]}")
        ax.set_title(windows[window], fontsize=10)
        ax.set_xlabel(X_LABEL, fontsize=9)
        ax.grid(alpha=0.3)
        if factor == 100.0:
            ax.set_ylim(-3, 103)
        if ax.lines:
            ax.legend(fontsize=7, loc="best")
    axes[0][0].set_ylabel(f"{what} {unit}", fontsize=9)
    fig.suptitle(f"{what[0].upper()}{what[1:]} {unit} against the PV forecast error")
    save_figure(fig, path)


def measured_figure(curves: Sequence[Mapping[str, Any]], controller: str,
                    windows: Mapping[str, str], path: Path) -> None:
    """The measured 24-h-lead PV error of ``controller``'s runs (the forecasts do not depend
    on the controller: they are made from the PV potential, not from what was used) against
    the noisy forecaster's nominal one (mean, min-max over seeds; on the diagonal they
    match), and the measured error of persistence and clear sky as horizontal lines."""
    fig, axes = plt.subplots(1, len(windows), squeeze=False, sharey=True,
                             figsize=(1.0 + 5.2 * len(windows), 4.6))
    for ax, window in zip(axes[0], windows, strict=True):
        top = 0.0
        noisy = [p for p in _points(curves, window, controller, "noisy")
                 if p["measured"]["mean"] is not None]
        if noisy:
            x = [p["x"] for p in noisy]
            ax.fill_between(x, [p["measured"]["lo"] for p in noisy],
                            [p["measured"]["hi"] for p in noisy], color="C0", alpha=0.18,
                            linewidth=0)
            ax.plot(x, [p["measured"]["mean"] for p in noisy], "o-", color="C0",
                    label="noisy: measured (band: min-max over seeds)")
            top = max(top, *x, *(p["measured"]["hi"] for p in noisy))
        for kind, color in (("persistence", "C2"), ("clearsky", "C3")):
            for p in _points(curves, window, controller, kind):
                ax.axhline(p["measured"]["mean"], color=color, linestyle="--", linewidth=1.2,
                           label=f"{_NAMES[kind]}: measured {p['measured']['mean']:.0f} %")
                top = max(top, p["measured"]["mean"])
        ax.plot([0, top], [0, top], color="grey", linewidth=0.8, label="measured = nominal")
        ax.set_title(windows[window], fontsize=10)
        ax.set_xlabel("nominal PV error at 24 h lead, [forecast] pv_error_pct [%]", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    axes[0][0].set_ylabel("measured PV error at 24 h lead [% of the true PV's RMS]",
                          fontsize=9)
    fig.suptitle(f"Measured against nominal PV forecast error (daylight steps; runs of "
                 f"{controller})")
    save_figure(fig, path)


def forecast_error_figures(out: Path, curves: Sequence[Mapping[str, Any]],
                           controllers: Sequence[str], windows: Mapping[str, str]
                           ) -> list[Path]:
    """``forecast_error_<metric>.png`` for every metric of :data:`PLOTTED` and
    ``forecast_error_measured.png`` in ``out``, a panel per kind of window (``windows``:
    kind -> the panel's title); the paths written."""
    paths = []
    for metric in PLOTTED:
        path = out / f"forecast_error_{metric}.png"
        metric_figure(curves, metric, controllers, windows, path)
        paths.append(path)
    path = out / "forecast_error_measured.png"
    measured_figure(curves, controllers[0], windows, path)
    paths.append(path)
    return paths
