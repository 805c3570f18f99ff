"""Closed-loop runs: conservation over a whole run, metrics by hand, the MPC's status gate
and fallback, and the paper's Gamma -> (c, d, x_bat) mapping."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.factory import make_controller, resolve
from resilient_hems.control.mpc.controller import gamma_to_command
from resilient_hems.control.mpc.problem import Plan
from resilient_hems.exogenous import build_exogenous
from resilient_hems.messages import SolveStatus
from resilient_hems.metrics import run_metrics
from resilient_hems.sim.loop import run_closed_loop
from resilient_hems.sim.record import DTYPES, Col

ONE_DAY = ScenarioConfig().updated(simulation={"days": 1.0})


@pytest.fixture(scope="module")
def exo():
    return build_exogenous(ONE_DAY)


@pytest.fixture(scope="module", params=["baseline", "mpc"])
def run(request, exo):
    controller = make_controller(resolve(ONE_DAY, request.param))
    return request.param, run_closed_loop(ONE_DAY, controller, exo)


def test_run_conserves_energy_and_follows_the_models(run):
    _, ts = run
    cfg = ONE_DAY
    b = cfg.battery
    assert len(ts) == 144
    lhs = ts["plant_pv_used_wh"] + ts["plant_discharge_wh"]
    rhs = ts["plant_house_load_wh"] + ts["plant_charge_wh"]
    np.testing.assert_allclose(lhs, rhs, atol=1e-7)
    delta = b.eta_charge * ts["plant_charge_wh"] - ts["plant_discharge_wh"] / b.eta_discharge
    np.testing.assert_allclose(ts["e_bat_next_wh"] - ts["e_bat_wh"], delta, atol=1e-7)
    # the state of one row is the next row's measurement
    np.testing.assert_allclose(ts["t_fr_c"].to_numpy()[1:], ts["t_fr_next_c"].to_numpy()[:-1])
    assert ts["e_bat_wh"].iloc[0] == b.initial_energy_wh
    assert ts["t_fr_c"].iloc[0] == cfg.fridge.initial_temp_c
    assert ts["e_bat_next_wh"].between(b.min_energy_wh - 1e-9, b.capacity_wh + 1e-9).all()
    # served secondary energy never exceeds demand, and only when powered
    assert (ts["secondary_served_wh"] <= ts["secondary_demand_wh"] + 1e-12).all()
    # a powered fridge could have had power
    assert (ts["plant_fridge_on"] <= ts["plant_fridge_power_available"]).all()


def test_mpc_keeps_the_first_day_in_the_band(exo):
    ts = run_closed_loop(ONE_DAY, make_controller(resolve(ONE_DAY, "mpc")), exo)
    m = run_metrics(ts, 600, 0.0, 4.0)
    # day 1 is the storm day but the battery starts full: the MPC has the energy it needs
    assert m["fridge_violation_h_per_day"] == 0.0
    assert m["fallback_steps"] == 0
    assert set(ts["source"]) == {"mpc"}


def test_metrics_by_hand():
    idx = pd.date_range("2017-09-11", periods=6, freq="10min", tz="-05:00")
    columns = {c.value: [0.0] * 6 for c in Col}
    columns.update(
        {
            "t_fr_c": [2.0, 4.5, 5.0, 1.0, 2.0, 3.0],
            "t_fr_next_c": [4.5, 5.0, 1.0, -0.5, 3.0, 3.5],
            "cmd_u_fr": [0, 1, 1, 1, 0, 0],
            "plant_fridge_on": [0, 0, 1, 1, 0, 0],
            "secondary_demand_wh": [0.0, 51.0, 51.0, 51.0, 51.0, 0.0],
            "plant_secondary_on": [0, 0, 1, 1, 0, 0],
            "secondary_served_wh": [0.0, 0.0, 51.0, 51.0, 0.0, 0.0],
            "pv_potential_wh": [0.0] * 6,
            "plant_pv_used_wh": [0.0] * 6,
            "plant_pv_spilled_wh": [0.0] * 6,
            "plant_charge_wh": [0.0] * 6,
            "plant_discharge_wh": [1.0] * 6,
            "e_bat_next_wh": [5000.0] * 6,
            "cmd_rate": [1.0] * 6,
            "plant_shortfall": [0, 1, 0, 0, 0, 0],
            "source": ["mpc", "fallback", "mpc", "mpc", "mpc", "mpc"],
            "solve_status": ["optimal", "time_limit", "optimal", "optimal", "optimal", "optimal"],
            "solve_time_s": [0.01, 0.02, 0.03, 0.04, 0.05, 0.06],
            "solve_gap": [0.0] * 6,
            "estimated_state": [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            "forecast_repaired": [0.0, 3.0, 0.0, 0.0, 0.0, 0.0],
        }
    )
    ts = pd.DataFrame(columns, index=idx).astype({c.value: t for c, t in DTYPES.items()})
    m = run_metrics(ts, 600, 0.0, 4.0, days=1.0)
    # violating end-of-step samples: 4.5, 5.0, -0.5 -> 3 samples of 1/6 h
    assert m["fridge_violation_h_per_day"] == pytest.approx(0.5)
    assert m["fridge_violation_degree_h"] == pytest.approx((0.5 + 1.0 + 0.5) / 6)
    # fridge needed power at rows 1 (commanded), 2 (commanded, above band): row 1 unserved
    assert m["fridge_not_served_h_per_day"] == pytest.approx(1 / 6)
    # secondary wanted in 4 steps, served in 2 -> 50 %
    assert m["secondary_not_served_pct"] == pytest.approx(50.0)
    assert m["fallback_steps"] == 1 and m["time_limit_steps"] == 1
    assert m["estimated_state_steps"] == 1 and m["forecast_repaired_steps"] == 1
    assert m["solve_time_s_median"] == pytest.approx(0.035)


def _cold_idle_frame(n: int, available: list[int]) -> pd.DataFrame:
    """``n`` steps of a cold fridge (2 degC) left idle, not needing power."""
    idx = pd.date_range("2017-09-11", periods=n, freq="10min", tz="-05:00")
    columns = {c.value: [0.0] * n for c in Col}
    columns.update({"t_fr_c": [2.0] * n, "t_fr_next_c": [2.0] * n, "cmd_rate": [1.0] * n,
                    "e_bat_next_wh": [1080.0] * n, "source": ["baseline"] * n,
                    "solve_status": ["n/a"] * n, "plant_fridge_power_available": available})
    return pd.DataFrame(columns, index=idx).astype({c.value: t for c, t in DTYPES.items()})


def test_food_safety_counts_the_hours_the_fridge_could_not_have_had_power():
    # 4 h (24 steps) with the bus down from 01:00, the fridge cold and not needing power:
    # the CDC rule fails at 05:00 although not one step was "not served"
    m = run_metrics(_cold_idle_frame(36, [1] * 6 + [0] * 24 + [1] * 6), 600, 0.0, 4.0)
    assert m["fridge_not_served_h_per_day"] == 0.0
    assert m["food_safe_cdc"] is False
    assert m["food_total_without_power_h"] == 4.0
    assert m["food_unsafe_since_cdc"] == "2017-09-11T05:00:00-05:00"
    assert m["food_safe_usda"] is True
    # the verdicts rest on the plant's true temperature, and the summary says so
    assert m["food_temperature_source"] == "plant"
    assert m["fridge_temperature_nan_samples"] == 0
    # the same fridge left idle by its controller with the energy there: safe
    m = run_metrics(_cold_idle_frame(36, [1] * 36), 600, 0.0, 4.0)
    assert m["food_total_without_power_h"] == 0.0 and m["food_safe_cdc"] is True


@pytest.mark.parametrize(
    ("gamma", "charge", "discharge", "rate"),
    [(-0.5, 0, 1, 1.0), (0.0, 0, 0, 1.0), (0.4, 1, 0, 1.0), (1.0, 1, 0, 1.0), (1.5, 1, 0, 2.0)],
)
def test_gamma_mapping_of_the_paper(gamma, charge, discharge, rate):
    cmd = gamma_to_command(1.0, 0.0, gamma, 2.0)
    assert (cmd.charge, cmd.discharge, cmd.rate, cmd.u_fr, cmd.u_s) == (
        charge, discharge, rate, 1, 0
    )


def test_failed_solve_falls_back_to_the_baseline_in_the_same_step(exo):
    def no_solution(inputs):
        nan = np.full(len(inputs.pv_wh), np.nan)
        return Plan(nan, nan, nan, nan, nan, float("nan"), status=SolveStatus.TIME_LIMIT,
                    gap=np.inf)

    mpc = make_controller(resolve(ONE_DAY, "mpc"), solve=lambda _model: no_solution)
    ts = run_closed_loop(ONE_DAY, mpc, exo)
    baseline = run_closed_loop(ONE_DAY, make_controller(resolve(ONE_DAY, "baseline")), exo)
    assert (ts["source"] == "fallback").all()
    # every step fell back, so the run is the baseline's, step for step
    np.testing.assert_array_equal(ts["plant_fridge_on"], baseline["plant_fridge_on"])
    np.testing.assert_allclose(ts["t_fr_next_c"], baseline["t_fr_next_c"])
    assert run_metrics(ts, 600, 0, 4)["fallback_steps"] == 144
