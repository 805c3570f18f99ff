"""Metrics of a closed-loop run, computed from its step records (the schema of
:mod:`resilient_hems.sim.record`), returned flat (one level of keys) for tables.

Definitions (all documented in REPRODUCTION.md):

* fridge violation: a sample is in violation when the fridge temperature at the end of a
  step lies outside ``[t_low, t_high]``; hours/day = violating samples x dt / days, and
  degree-hours integrate the distance to the band.
* fridge not served: steps in which the fridge needed power and did not get it; it
  "needed" power when its controller asked for it or when it started the step above the
  band. Primary resiliency = 24 h minus this, per day (the paper's fig. 8 measure).
* secondary not served: steps in which secondary load was wanted (schedule) but not
  powered, in % of the steps in which it was wanted.
* failed steps: steps whose forecast, estimate or decision raised, or ran past
  ``[supervisor] step_deadline_s`` (``step_error`` not empty); each took the supervisor's
  safe default.
* food safety (``food_safety``): the time above 40 °F (4.444 °C) and without power over
  the run and the longest spell of each, and whether the food is still safe by the USDA
  rule (more than 2 h above 40 °F in all) and the paper's CDC rule (4 h or more without
  power in all: the fridge could not have had power, ``plant_fridge_power_available`` 0,
  or needed it and got none), with the time each first failed. The temperatures are the
  plant's true ones (``t_fr_c``, ``t_fr_next_c``), never the controller's readings or the
  supervisor's estimates: ``food_temperature_source`` says so in every summary.
* the grid and the always-on load: the energy imported from the grid, the steps the
  supervisor's normal mode decided (the grid up, no outage expected), and the always-on
  load's energy served and the steps it was not (the AC bus down).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from resilient_hems.food_safety import DEFAULT_RULES, FoodSafetyRules, food_safety_metrics
from resilient_hems.messages import DecisionSource, SolveStatus
from resilient_hems.sim.record import Col, check_schema


def _percentiles(name: str, x: np.ndarray) -> dict[str, float]:
    stats = {"median": np.median, "p95": lambda v: np.percentile(v, 95),
             "p99": lambda v: np.percentile(v, 99), "max": np.max, "mean": np.mean}
    return {f"{name}_{k}": float(f(x)) if x.size else 0.0 for k, f in stats.items()}


def fridge_needs(ts: pd.DataFrame, t_high_c: float) -> tuple[np.ndarray, np.ndarray]:
    """Per step of the records ``ts``: whether the fridge needed power (its controller asked
    for it, ``cmd_u_fr`` 1, or what was asked is unknown, -1: a step the live service missed;
    or it began the step above the band, ``t_fr_c > t_high_c`` [degC]) and whether it needed
    power and did not get it: the compressor was not known to be powered
    (``plant_fridge_on`` other than 1: off, or -1, unknown, from a plant that reports no
    truth), erring towards "not served". The one definition of the metric and of
    ``hems survival``'s fridge time."""
    needed = (ts[Col.CMD_U_FR.value].to_numpy() != 0) | (
        ts[Col.T_FR_C.value].to_numpy() > t_high_c)
    return needed, needed & (ts[Col.PLANT_FRIDGE_ON.value].to_numpy() != 1)


def always_on_not_served_steps(ts: pd.DataFrame, step_s: float, always_on_w: float) -> int:
    """Steps in which the always-on load of ``always_on_w`` [W] was not served (0 without
    one)."""
    if always_on_w <= 0:
        return 0
    want_wh = always_on_w * step_s / 3600.0
    return int((ts[Col.ALWAYS_ON_SERVED_WH.value].to_numpy() < want_wh * (1 - 1e-9)).sum())


def run_metrics(
    ts: pd.DataFrame, step_s: float, t_low_c: float, t_high_c: float, days: float | None = None,
    food: FoodSafetyRules = DEFAULT_RULES, always_on_w: float = 0.0,
) -> dict[str, Any]:
    """All metrics of one run, with the food-safety verdicts of ``food``
    (``food_safety``). ``days`` defaults to the simulated length; ``always_on_w``: the
    always-on load the run had [W] (``[loads]``). The one place a run's step records are
    checked against the schema (``check_schema``)."""
    check_schema(ts)

    def col(c: Col) -> np.ndarray:
        return ts[c.value].to_numpy()

    step_h = step_s / 3600.0
    days = len(ts) * step_h / 24.0 if days is None else days
    t_next = col(Col.T_FR_NEXT_C)
    below = np.clip(t_low_c - t_next, 0, None)
    above = np.clip(t_next - t_high_c, 0, None)
    violating = (below > 0) | (above > 0)
    _, not_served = fridge_needs(ts, t_high_c)
    wanted = col(Col.SECONDARY_DEMAND_WH) > 0
    s_on = col(Col.PLANT_SECONDARY_ON) == 1
    n_wanted = int(wanted.sum())
    sources = ts[Col.SOURCE.value].astype(str).to_numpy()
    solved = ~np.isin(sources, [DecisionSource.BASELINE, DecisionSource.SAFE_DEFAULT,
                                DecisionSource.NORMAL])
    solve_times = col(Col.SOLVE_TIME_S)[solved].astype(float)
    gaps = col(Col.SOLVE_GAP)[solved & (sources == DecisionSource.MPC)].astype(float)
    fridge_nh = float(not_served.sum() * step_h / days)
    charge, discharge = col(Col.PLANT_CHARGE_WH), col(Col.PLANT_DISCHARGE_WH)
    e_next = col(Col.E_BAT_NEXT_WH)
    statuses = ts[Col.SOLVE_STATUS.value].astype(str).to_numpy()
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
        "secondary_served_wh": float(col(Col.SECONDARY_SERVED_WH).sum()),
        "secondary_demand_wh": float(col(Col.SECONDARY_DEMAND_WH).sum()),
        "pv_potential_wh": float(col(Col.PV_POTENTIAL_WH).sum()),
        "pv_used_wh": float(col(Col.PLANT_PV_USED_WH).sum()),
        "pv_spilled_wh": float(col(Col.PLANT_PV_SPILLED_WH).sum()),
        "battery_charge_wh": float(charge.sum()),
        "battery_discharge_wh": float(discharge.sum()),
        "battery_throughput_wh": float(charge.sum() + discharge.sum()),
        "battery_final_wh": float(e_next[-1]),
        "battery_min_wh": float(e_next.min()),
        "fast_charge_steps": int((col(Col.CMD_RATE) > 1).sum()),
        "shortfall_steps": int(col(Col.PLANT_SHORTFALL).sum()),
        "fallback_steps": int((sources == DecisionSource.FALLBACK).sum()),
        "previous_plan_steps": int((sources == DecisionSource.PREVIOUS_PLAN).sum()),
        "safe_default_steps": int((sources == DecisionSource.SAFE_DEFAULT).sum()),
        # steps whose forecast, estimate or decision raised or passed the step's deadline
        # (each took the safe default; counted in safe_default_steps too)
        "failed_steps": int((ts[Col.STEP_ERROR.value].astype(str).to_numpy() != "").sum()),
        "estimated_state_steps": int(col(Col.ESTIMATED_STATE).sum()),
        "forecast_repaired_steps": int((col(Col.FORECAST_REPAIRED) > 0).sum()),
        "time_limit_steps": int((statuses == SolveStatus.TIME_LIMIT).sum()),
        **_percentiles("solve_time_s", solve_times),
        "solve_gap_median": float(np.median(gaps)) if gaps.size else 0.0,
        "solve_gap_max": float(gaps.max()) if gaps.size else 0.0,
        **food_metrics(ts, step_s, t_high_c, food),
        "food_temperature_source": "plant",
        "grid_import_wh": float(col(Col.GRID_IMPORT_WH).sum()),
        "normal_mode_steps": int((sources == DecisionSource.NORMAL).sum()),
        "always_on_served_wh": float(col(Col.ALWAYS_ON_SERVED_WH).sum()),
        "always_on_not_served_steps": always_on_not_served_steps(ts, step_s, always_on_w),
    }


def food_metrics(ts: pd.DataFrame, step_s: float, t_high_c: float,
                 food: FoodSafetyRules = DEFAULT_RULES) -> dict[str, Any]:
    """The food-safety metrics of the step records ``ts`` (``food_safety``), on the plant's
    truth columns; a step without them (NaN, flags -1: a step the live service missed and
    never learnt the outcome of) counts as warm and without power, so a verdict of records
    with holes errs towards unsafe. Needs no check of the schema: the live service scores
    its whole log so, holes and all (``service.serve.log_metrics``)."""
    needed, _ = fridge_needs(ts, t_high_c)
    return food_safety_metrics(
        pd.DatetimeIndex(ts.index), ts[Col.T_FR_C.value].to_numpy(),
        ts[Col.T_FR_NEXT_C.value].to_numpy(), needed,
        ts[Col.PLANT_FRIDGE_ON.value].to_numpy() == 1,
        ts[Col.PLANT_FRIDGE_POWER_AVAILABLE.value].to_numpy() == 1, step_s, t_high_c, food)
