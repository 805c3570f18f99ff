"""The live service's status plot (``service.status``, ``GET /plot.png``): the fridge
temperature and the battery energy measured over the last hours and planned over the next,
the fridge's band, and each circuit's commands and plan, as a PNG."""

from __future__ import annotations

import io
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
from matplotlib.dates import AutoDateLocator, DateFormatter
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from resilient_hems.sim.record import Col


class PlanSeries(NamedTuple):
    """A saved plan, checked: its step [s], the end of each planned step (``times[k]`` =
    plan time + (k + 1) x step), the states at those times and the circuits' plan and the
    battery's planned charge for each step (one length, the horizon)."""

    time: pd.Timestamp
    step_s: float
    mode: str | None
    source: str | None
    times: pd.DatetimeIndex
    t_fr_c: np.ndarray
    e_bat_wh: np.ndarray
    u_fr: np.ndarray
    u_s: np.ndarray
    gamma: np.ndarray


PLAN_LISTS = ("t_fr_c", "e_bat_wh", "u_fr", "u_s", "gamma")
"""The plan's lists, one value a step of the horizon."""


def _naive(times: pd.DatetimeIndex, tz: Any) -> pd.DatetimeIndex:
    """Times as wall-clock times of ``tz`` without the zone (what matplotlib draws)."""
    return pd.DatetimeIndex(times).tz_convert(tz).tz_localize(None)


def _when(time: pd.Timestamp) -> str:
    """``2017-09-11 05:50 UTC-05:00``."""
    off = time.strftime("%z")
    return f"{time:%Y-%m-%d %H:%M} UTC{off[:3]}:{off[3:]}"


def status_plot(frame: pd.DataFrame, series: PlanSeries | None, band: tuple[float, float],
                step_s: float, window: pd.Timedelta, waiting: str, usda_temp_c: float
                ) -> bytes:
    """A PNG: the fridge temperature and the battery energy of the step records ``frame``
    over the ``window`` to its last step (the estimate dotted) and the plan ``series`` over
    the ``window`` after it (dashed), the fridge ``band`` and ``usda_temp_c`` [degC], and
    each circuit's commands and plan as steps of ``step_s`` [s]; ``waiting`` is written on
    an empty figure when there is neither."""
    fig = Figure(figsize=(12.0, 5.6), dpi=100, layout="constrained")
    axes = fig.subplots(3, 1, sharex=True, height_ratios=[3, 2, 1.3])
    if frame.empty and series is None:
        for ax in axes:
            ax.set_axis_off()
        fig.text(0.5, 0.5, waiting, ha="center", va="center", fontsize=20, color="#4b5563")
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        return buf.getvalue()
    now = frame.index[-1] if not frame.empty else series.time
    tz = now.tz
    recent = frame[frame.index > now - window] if not frame.empty else frame
    if series is not None:
        keep = series.times <= series.time + window
        series = series._replace(times=series.times[keep], **{
            k: getattr(series, k)[:int(keep.sum())] for k in PLAN_LISTS})
    ax_t, ax_e, ax_u = axes
    low, high = band
    ax_t.axhspan(low, high, color="#16a34a", alpha=0.12, label=f"band {low:g}–{high:g} °C")
    ax_t.axhline(usda_temp_c, color="#dc2626", lw=0.8, ls=":",
                 label="40 °F (USDA)")
    lanes = ((Col.CMD_U_FR, "u_fr", 1.4, "fridge"), (Col.CMD_U_S, "u_s", 0.0, "secondary"))
    if not recent.empty:
        hist_t = _naive(pd.DatetimeIndex(recent.index), tz)
        for ax, measured, estimate in ((ax_t, Col.MEASURED_T_FR_C, Col.EST_T_FR_C),
                                       (ax_e, Col.MEASURED_E_BAT_WH, Col.EST_E_BAT_WH)):
            ax.plot(hist_t, recent[measured.value], color="#1d4ed8", lw=2, marker=".",
                    ms=4, label="measured")
            ax.plot(hist_t, recent[estimate.value], color="#6b7280", lw=1, ls=":",
                    label="estimate")
        edges = _naive(pd.DatetimeIndex(
            [*recent.index, recent.index[-1] + pd.Timedelta(seconds=step_s)]), tz)
        for col, _, base, _ in lanes:
            on = np.where(recent[col.value].to_numpy() == 1, 1.0, 0.0)
            ax_u.fill_between(edges, base, base + np.append(on, on[-1]), step="post",
                              color="#1d4ed8", alpha=0.55, lw=0)
    if series is not None and len(series.times):
        plan_t = _naive(series.times, tz)
        ax_t.plot(plan_t, series.t_fr_c, color="#ea580c", lw=2, ls="--", label="plan")
        ax_e.plot(plan_t, series.e_bat_wh, color="#ea580c", lw=2, ls="--", label="plan")
        starts = _naive(pd.DatetimeIndex([series.time, *series.times]), tz)
        for _, key, base, _ in lanes:
            on = np.where(getattr(series, key) >= 0.5, 1.0, 0.0)
            ax_u.fill_between(starts, base, base + np.append(on, on[-1]), step="post",
                              color="#ea580c", alpha=0.55, lw=0)
    for ax in axes:
        ax.axvline(_naive(pd.DatetimeIndex([now]), tz)[0], color="#111827", lw=1)
        ax.grid(True, color="#e5e7eb")
    ax_t.set_ylabel("fridge [°C]")
    ax_e.set_ylabel("battery [Wh]")
    for ax in (ax_t, ax_e):
        ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=9, frameon=False)
    ax_u.set_yticks([base + 0.5 for _, _, base, _ in lanes], [n for *_, n in lanes])
    ax_u.set_ylim(-0.2, 2.6)
    ax_u.set_ylabel("circuits")
    ax_u.legend(handles=[Patch(color="#1d4ed8", alpha=0.55, label="commanded"),
                         Patch(color="#ea580c", alpha=0.55, label="planned")],
                title="on:", loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=9,
                title_fontsize=9, frameon=False)
    off = now.strftime("%z")
    ax_u.set_xlabel(f"time (UTC{off[:3]}:{off[3:]}); the line: the last step")
    locator = AutoDateLocator(minticks=6, maxticks=14)
    ax_u.xaxis.set_major_locator(locator)
    ax_u.xaxis.set_major_formatter(DateFormatter("%H:%M\n%b %d"))
    fig.suptitle(f"The last 24 h measured, the next 24 h planned (last step {_when(now)})",
                 fontsize=12, x=0.01, ha="left")
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
