"""Figures of a reproduction (the paper's figs. 3, 5, 6 and the inputs), drawn from the
time-series files in a results folder. Legends stand above their axes, outside the data,
so that no scenario's data hides under one (issue 18).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.dates as mdates
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from resilient_hems.config import ScenarioConfig
from resilient_hems.exogenous import Exogenous


def save_figure(fig: plt.Figure, path: Path) -> None:
    """Write ``fig`` to ``path`` under a temporary name and a rename, then close it."""
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def _legend_above(ax: plt.Axes, title: str = "") -> None:
    """The axes' legend in one row above them, at the right, outside the data, and the
    axes' title (if any) at the left beside it."""
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=len(handles),
              frameon=False, borderaxespad=0.2, fontsize="small")
    if title:
        ax.set_title(title, loc="left")


def _time_axis(ax: plt.Axes) -> None:
    ax.xaxis.set_major_formatter(mdates.DateFormatter("%m-%d"))
    ax.set_xlabel("date (2017, local standard time)")
    ax.grid(alpha=0.3)


def read_timeseries(out: Path, name: str) -> pd.DataFrame:
    ts = pd.read_csv(out / f"timeseries_{name}.csv", index_col="time")
    ts.index = pd.to_datetime(ts.index).tz_localize(None)
    return ts


def fridge_and_battery(ts: pd.DataFrame, cfg: ScenarioConfig, title: str, path: Path) -> None:
    """Paper fig. 5a/5b: fridge temperature with its band, and battery energy."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    ax1.plot(ts.index, ts["t_fr_c"], lw=0.8, label="fridge temperature")
    ax1.axhspan(cfg.fridge.t_low_c, cfg.fridge.t_high_c, color="tab:green", alpha=0.15,
                label="allowed band")
    ax1.set_ylabel("fridge temperature [°C]")
    _legend_above(ax1, title)
    ax1.grid(alpha=0.3)
    ax2.plot(ts.index, ts["e_bat_wh"], lw=0.9, color="tab:orange")
    ax2.axhline(cfg.battery.min_energy_wh, color="k", ls="--", lw=0.7, label="E_lo, E_hi")
    ax2.axhline(cfg.battery.capacity_wh, color="k", ls="--", lw=0.7)
    ax2.set_ylabel("battery energy [Wh]")
    _legend_above(ax2)
    _time_axis(ax2)
    save_figure(fig, path)


def secondary_served(ts: pd.DataFrame, title: str, path: Path) -> None:
    """Paper fig. 5c/5d: secondary demand and what was served, as power."""
    step_h = (ts.index[1] - ts.index[0]).total_seconds() / 3600.0
    fig, ax = plt.subplots(figsize=(10, 3.5))
    ax.fill_between(ts.index, ts["secondary_demand_wh"] / step_h, step="post", alpha=0.3,
                    label="demand")
    ax.step(ts.index, ts["secondary_served_wh"] / step_h, where="post", lw=0.8,
            label="served")
    ax.set_ylabel("secondary load [W]")
    _legend_above(ax, title)
    _time_axis(ax)
    save_figure(fig, path)


def violation_over_time(runs: dict[str, pd.DataFrame], cfg: ScenarioConfig, path: Path) -> None:
    """Paper fig. 6: distance of the fridge temperature to the band, per controller.

    The runs that stray least are drawn last, over the others, and a run that never leaves
    the band is a thick line at 0 above the axis (the y axis starts below 0) and says so in
    the legend: the MPC's line is otherwise lost on the axis under the baseline's."""
    fig, ax = plt.subplots(figsize=(10, 3.5))
    lo, hi = cfg.fridge.t_low_c, cfg.fridge.t_high_c
    dists = {name: (np.clip(ts["t_fr_next_c"] - hi, 0, None)
                    + np.clip(lo - ts["t_fr_next_c"], 0, None)) for name, ts in runs.items()}
    peak = {name: float(np.nanmax(d.to_numpy(), initial=0.0)) for name, d in dists.items()}
    for z, name in enumerate(sorted(dists, key=lambda n: -peak[n])):
        never = peak[name] == 0.0
        ax.plot(dists[name].index, dists[name], lw=2.0 if never else 0.8, zorder=3 + z,
                color=f"C{list(runs).index(name)}",
                label=f"{name} (always in the band)" if never else name)
    top = max([1.0, *peak.values()])
    ax.set_ylim(-0.06 * top, 1.05 * top)
    ax.set_ylabel(f"violation of the {lo:g}–{hi:g} °C band [°C]")
    _legend_above(ax, "distance of the fridge temperature to its band")
    _time_axis(ax)
    save_figure(fig, path)


def daily_secondary_demand(exo: Exogenous, step_s: int, path: Path) -> None:
    """Paper fig. 3: one day of secondary demand."""
    per_day = 86400 // step_s
    hours = np.arange(per_day) * step_s / 3600.0
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.step(hours, exo.secondary_wh[:per_day] * 3600.0 / step_s, where="post")
    ax.set_xlabel("hour of day [h]")
    ax.set_ylabel("secondary demand [W]")
    ax.set_xticks(range(0, 25, 3))
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def inputs(exo: Exogenous, step_s: int, path: Path) -> None:
    """PV potential, ambient and indoor temperature over the run."""
    n = exo.n_steps
    idx = exo.times[:n].tz_localize(None)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    ax1.plot(idx, exo.pv_wh[:n] * 3600.0 / step_s, lw=0.8)
    ax1.set_ylabel("PV power potential [W]")
    ax1.set_title("inputs: PV power potential, ambient and house temperature", loc="left")
    ax1.grid(alpha=0.3)
    ax2.plot(idx, exo.weather["temp_air"].to_numpy()[:n], lw=0.8, label="ambient T_am")
    ax2.plot(idx, exo.t_house_c[:n], lw=0.8, label="house T_house (AC off)")
    ax2.set_ylabel("temperature [°C]")
    _legend_above(ax2)
    _time_axis(ax2)
    save_figure(fig, path)


def reproduction_figures(
    out: Path, cfg: ScenarioConfig, exo: Exogenous, names: list[str]
) -> list[Path]:
    """Draw every figure of a reproduction into ``out``; return the paths."""
    runs = {name: read_timeseries(out, name) for name in names}
    paths = []
    for name, ts in runs.items():
        p = out / f"fig5_fridge_battery_{name}.png"
        fridge_and_battery(ts, cfg, f"{name}: fridge temperature and battery energy", p)
        q = out / f"fig5_secondary_{name}.png"
        secondary_served(ts, f"{name}: secondary demand and served", q)
        paths += [p, q]
    shown = {k: v for k, v in runs.items() if k in ("baseline", "mpc")} or runs
    paths.append(out / "fig6_violation.png")
    violation_over_time(shown, cfg, paths[-1])
    paths.append(out / "fig3_secondary_demand.png")
    daily_secondary_demand(exo, cfg.simulation.step_s, paths[-1])
    paths.append(out / "inputs.png")
    inputs(exo, cfg.simulation.step_s, paths[-1])
    return paths
