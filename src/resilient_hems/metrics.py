"""Metrics of a closed-loop run, computed from its time series (the table of
:func:`resilient_hems.sim.loop.run_closed_loop`).

Definitions (all documented in REPRODUCTION.md):

* fridge violation: a sample is in violation when the fridge temperature at the end of a
  step lies outside ``[t_low, t_high]``; hours/day = violating samples x dt / days, and
  degree-hours integrate the distance to the band.
* fridge not served: steps in which the fridge needed power and did not get it; it
  "needed" power when its controller asked for it or when it started the step above the
  band. Primary resiliency = 24 h minus this, per day (the paper's fig. 8 measure).
* secondary not served: steps in which secondary load was wanted (schedule) but not
  powered, in % of the steps in which it was wanted.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd


def _percentiles(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {"median": 0.0, "p95": 0.0, "p99": 0.0, "max": 0.0, "mean": 0.0}
    return {
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "p99": float(np.percentile(x, 99)),
        "max": float(x.max()),
        "mean": float(x.mean()),
    }


def run_metrics(
    ts: pd.DataFrame, step_s: float, t_low_c: float, t_high_c: float, days: float | None = None
) -> dict[str, Any]:
    """All metrics of one run. ``days`` defaults to the simulated length."""
    step_h = step_s / 3600.0
    days = len(ts) * step_h / 24.0 if days is None else days
    t_next = ts["t_fr_next_c"].to_numpy()
    below = np.clip(t_low_c - t_next, 0, None)
    above = np.clip(t_next - t_high_c, 0, None)
    violating = (below > 0) | (above > 0)
    fridge_on = ts["plant_fridge_on"].to_numpy()
    needed = (ts["cmd_u_fr"].to_numpy() == 1) | (ts["t_fr_c"].to_numpy() > t_high_c)
    not_served = needed & (fridge_on == 0)
    wanted = ts["secondary_demand_wh"].to_numpy() > 0
    s_on = ts["plant_secondary_on"].to_numpy() == 1
    n_wanted = int(wanted.sum())
    sources = ts["source"].astype(str)
    mpc_steps = ~sources.isin(["baseline", "safe_default"])
    solve_times = ts.loc[mpc_steps, "solve_time_s"].to_numpy(dtype=float)
    gaps = ts.loc[mpc_steps & (sources == "mpc"), "solve_gap"].to_numpy(dtype=float)
    fridge_nh = float(not_served.sum() * step_h / days)
    return {
        "days": days,
        "steps": len(ts),
        "fridge_violation_h_per_day": float(violating.sum() * step_h / days),
        "fridge_violation_samples": int(violating.sum()),
        "fridge_violation_above_h_per_day": float((above > 0).sum() * step_h / days),
        "fridge_violation_below_h_per_day": float((below > 0).sum() * step_h / days),
        "fridge_violation_degree_h": float((below + above).sum() * step_h),
        "fridge_max_c": float(t_next.max()),
        "fridge_min_c": float(t_next.min()),
        "fridge_not_served_h_per_day": fridge_nh,
        "primary_resiliency_h_per_day": 24.0 - fridge_nh,
        "secondary_not_served_pct": (
            100.0 * float((wanted & ~s_on).sum()) / n_wanted if n_wanted else 0.0
        ),
        "secondary_served_wh": float(ts["secondary_served_wh"].sum()),
        "secondary_demand_wh": float(ts["secondary_demand_wh"].sum()),
        "pv_potential_wh": float(ts["pv_potential_wh"].sum()),
        "pv_used_wh": float(ts["plant_pv_used_wh"].sum()),
        "pv_spilled_wh": float(ts["plant_pv_spilled_wh"].sum()),
        "battery_charge_wh": float(ts["plant_charge_wh"].sum()),
        "battery_discharge_wh": float(ts["plant_discharge_wh"].sum()),
        "battery_throughput_wh": float(
            ts["plant_charge_wh"].sum() + ts["plant_discharge_wh"].sum()
        ),
        "battery_final_wh": float(ts["e_bat_next_wh"].iloc[-1]),
        "battery_min_wh": float(ts["e_bat_next_wh"].min()),
        "fast_charge_steps": int((ts["cmd_rate"] > 1).sum()),
        "shortfall_steps": int(ts["plant_shortfall"].sum()),
        "fallback_steps": int((sources == "fallback").sum()),
        "previous_plan_steps": int((sources == "previous_plan").sum()),
        "safe_default_steps": int((sources == "safe_default").sum()),
        "estimated_state_steps": int(ts["estimated_state"].sum()),
        "forecast_repaired_steps": int((ts["forecast_repaired"] > 0).sum()),
        "time_limit_steps": int((ts["solve_status"].astype(str) == "time_limit").sum()),
        "solve_time_s": _percentiles(solve_times),
        "solve_gap": {"median": float(np.median(gaps)) if gaps.size else 0.0,
                      "max": float(gaps.max()) if gaps.size else 0.0},
    }
