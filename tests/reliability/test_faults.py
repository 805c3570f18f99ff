"""Controller faults in the closed loop: each run completes, the fallback chain and the
estimator act as specified, and the fridge never does worse than the baseline alone."""

from __future__ import annotations

import numpy as np
import pytest

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.factory import make_controller, resolve
from resilient_hems.control.supervisor import repair_series
from resilient_hems.estimate import make_estimator
from resilient_hems.exogenous import build_exogenous
from resilient_hems.messages import Forecast, Observation, Served
from resilient_hems.metrics import run_metrics
from resilient_hems.sim.loop import run_closed_loop

DAY = ScenarioConfig().updated(simulation={"days": 1.0})


@pytest.fixture(scope="module")
def exo():
    return build_exogenous(DAY)


def _run(exo, kind="mpc", **faults):
    cfg = DAY.updated(faults=faults) if faults else DAY
    ts = run_closed_loop(cfg, make_controller(resolve(cfg, kind)), exo)
    return ts, run_metrics(ts, 600, 0.0, 4.0)


@pytest.fixture(scope="module")
def baseline(exo):
    return _run(exo, "baseline")[1]


def _commands_are_binary(ts):
    for col in ("cmd_u_fr", "cmd_u_s", "cmd_charge", "cmd_discharge"):
        assert set(ts[col].unique()) <= {0, 1}


def test_solver_failures_use_the_previous_plan_then_the_baseline(exo, baseline):
    ts, m = _run(exo, solver_failure_rate=0.3, seed=1)
    failed = ts["solve_status"] == "injected_failure"
    assert 25 <= failed.sum() <= 65  # 30 % of 144 = 43
    # each failed step was served by the shifted previous plan or the baseline, same step
    assert set(ts.loc[failed, "source"]) <= {"previous_plan", "fallback"}
    assert (ts.loc[~failed, "source"] == "mpc").all()
    assert m["previous_plan_steps"] + m["fallback_steps"] == failed.sum()
    _commands_are_binary(ts)
    assert m["fridge_violation_h_per_day"] <= baseline["fridge_violation_h_per_day"]


def test_every_solve_failing_is_the_baseline_exactly(exo, baseline):
    _, m = _run(exo, solver_failure_rate=1.0)
    assert m["fallback_steps"] == 144 and m["previous_plan_steps"] == 0
    assert m["fridge_violation_h_per_day"] == baseline["fridge_violation_h_per_day"]


def test_a_crashing_solver_is_caught_and_the_step_falls_back(exo):
    def crash(_inputs):
        raise RuntimeError("solver segfault stand-in")

    sup = make_controller(resolve(DAY, "mpc"), solve=lambda _model: crash)
    ts = run_closed_loop(DAY, sup, exo)
    assert (ts["source"] == "fallback").all()
    assert ts["solve_status"].str.startswith("error: RuntimeError").all()


def test_sensor_dropouts_are_estimated_never_commanded_from_nan(exo, baseline):
    ts, m = _run(exo, sensor_dropout_rate=0.1, seed=2)
    assert ts["measured_t_fr_c"].isna().sum() > 5
    assert m["estimated_state_steps"] >= ts["measured_t_fr_c"].isna().sum()
    assert m["safe_default_steps"] == 0  # isolated dropouts never outlast the estimator
    _commands_are_binary(ts)
    assert m["fridge_violation_h_per_day"] <= baseline["fridge_violation_h_per_day"]


def test_frozen_sensors_older_than_the_limit_count_as_missing(exo, baseline):
    ts, m = _run(exo, sensor_stale_rate=0.05, stale_steps=12, seed=3)
    assert m["fridge_violation_h_per_day"] <= baseline["fridge_violation_h_per_day"]
    assert m["estimated_state_steps"] > 0
    # a reading frozen 12 steps = 2 h is older than the 300-s limit from its second step,
    # and after 6 estimated steps the supervisor switches to the safe default
    assert m["safe_default_steps"] > 0
    safe = ts[ts["source"] == "safe_default"]
    assert (safe["cmd_u_s"] == 0).all()


def test_noisy_sensors_are_used_as_read_and_the_run_degrades_gracefully(exo, baseline):
    ts, m = _run(exo, sensor_noise_c=0.5, sensor_noise_wh=50.0, seed=5)
    seen = ts["measured_t_fr_c"] - ts["t_fr_c"]
    assert 0.3 < seen.std() < 0.7  # the controller saw the noise ...
    assert m["estimated_state_steps"] == 0  # ... and plausible readings are not discarded
    _commands_are_binary(ts)
    assert m["fridge_violation_h_per_day"] <= baseline["fridge_violation_h_per_day"]


def test_long_outage_of_the_fridge_sensor_goes_to_the_safe_default():
    sup = make_controller(resolve(DAY, "baseline"))
    exo = build_exogenous(DAY)
    fc = Forecast(exo.pv_wh, exo.t_house_c, exo.secondary_wh)
    estimator = make_estimator(DAY)
    decisions = []

    def step(k: int, t: float):
        served = None if not decisions else Served(decisions[-1].command.u_fr, 0, 0.0, 0.0)
        obs = Observation(time=exo.times[k], t_fr_c=t, e_bat_wh=4000.0, served=served)
        return sup.decide(obs, fc, estimator.estimate(obs, fc))

    for k in range(12):
        decisions.append(step(k, 2.0 if k == 0 else float("nan")))
    # step 0 measured, steps 1-6 estimated from the model, then the safe default, which
    # goes on from the model's estimate (tests/reliability/test_safe_default.py)
    assert [d.source for d in decisions[:7]] == ["baseline"] * 7
    assert [d.source for d in decisions[7:]] == ["safe_default"] * 5
    assert all(d.status_detail.startswith("fridge model estimate") for d in decisions[7:])
    assert all(d.command.u_s == 0 for d in decisions[7:])
    # a reading back on both sensors ends it at once
    back = step(12, 2.0)
    assert back.source == "baseline" and not back.estimated_state


def test_forecast_holes_and_short_forecasts_are_repaired(exo, baseline):
    ts, m = _run(exo, forecast_gap_rate=0.3, forecast_short_rate=0.2, seed=4)
    assert m["forecast_repaired_steps"] > 20
    assert (ts["source"] == "mpc").all()
    assert m["fridge_violation_h_per_day"] <= baseline["fridge_violation_h_per_day"]


def test_a_grossly_wrong_pv_forecast_is_detected_and_replaced(exo, baseline):
    ts, m = _run(exo, forecast_pv_scale=3.0)
    # daylight steps see the tripled forecast disagree with the measured PV
    assert m["forecast_repaired_steps"] > 30
    assert (ts["source"] == "mpc").all()
    assert m["fridge_violation_h_per_day"] <= baseline["fridge_violation_h_per_day"]


def test_a_perfect_forecast_is_never_touched(exo):
    ts, m = _run(exo)
    assert m["forecast_repaired_steps"] == 0
    assert (ts["forecast_repaired"] == 0).all()


def test_repair_series_by_hand():
    x, n = repair_series(np.array([np.nan, 1.0, np.nan, np.nan, 4.0]), 5, 2)
    assert x.tolist() == [1.0, 1.0, 1.0, 1.0, 4.0] and n == 3
    # padding copies the value one period (here 2 steps) earlier
    y, m = repair_series(np.array([1.0, 2.0, 3.0]), 6, 2)
    assert y.tolist() == [1.0, 2.0, 3.0, 2.0, 3.0, 2.0] and m == 3
    z, k = repair_series(np.array([np.nan, np.nan]), 2, 2)
    assert z.tolist() == [0.0, 0.0] and k == 2


def test_same_seed_same_results_bit_for_bit(exo):
    faults = {"solver_failure_rate": 0.2, "sensor_dropout_rate": 0.05, "sensor_noise_c": 0.1,
              "forecast_gap_rate": 0.1, "seed": 7}
    a, ma = _run(exo, **faults)
    b, mb = _run(exo, **faults)
    cols = [c for c in a.columns if c != "solve_time_s"]
    assert a[cols].equals(b[cols])
    timing = [k for k in ma if k.startswith("solve_time_s")]
    assert len(timing) == 5
    for k in timing:
        ma.pop(k), mb.pop(k)
    assert ma == mb
