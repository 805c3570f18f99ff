"""Less sensing: door openings the models do not know, a house without a fridge
thermometer (the model on the compressor's history), one without a battery gauge (coulomb
counting from full, re-anchored whenever the battery is full), and flow meters that
drift. Expectations are written out here: the plant's recursion, the counted energy."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from resilient_hems.config import ScenarioConfig
from resilient_hems.estimate import make_estimator
from resilient_hems.estimate.sensors import MissingSensors
from resilient_hems.messages import Command, Forecast, Observation, Served, StateSource
from resilient_hems.models.doors import DOOR_HOURS, door_disturbance_sd_c, door_openings_c
from resilient_hems.models.fridge import fridge_dynamics
from resilient_hems.sim.plant import plant_params, plant_step
from resilient_hems.studies.engine import Engine
from resilient_hems.studies.reproduction_doc import sensing_table
from resilient_hems.studies.scenario import resolve_scenario, run_scenario
from resilient_hems.studies.sensing import QUICK, RESULTS, TABLE, SensingSpec, run_sensing

DAY = ScenarioConfig().updated(simulation={"days": 1.0})
FR = fridge_dynamics(DAY.fridge, DAY.simulation.step_s)


def test_a_door_opening_adds_its_heat_over_the_fridges_capacitance():
    p = plant_params(DAY)
    cmd = Command(u_fr=0, u_s=0)
    closed = plant_step(3.0, 4000.0, cmd, 0.0, 28.0, 0.0, p)
    opened = plant_step(3.0, 4000.0, cmd, 0.0, 28.0, 0.0, p, door_gain_c=0.5)
    assert opened.t_fr_c - closed.t_fr_c == pytest.approx(0.5, abs=1e-12)
    assert opened.e_bat_wh == closed.e_bat_wh


def test_door_openings_come_at_the_configured_rate_by_day_only():
    cfg = DAY.updated(faults={"door_openings_per_day": 12, "door_opening_heat_j": 8937.4})
    times = pd.date_range("2017-01-01", periods=144 * 400, freq="600s", tz="-05:00")
    gain = door_openings_c(cfg, times)
    heat_c = 8937.4 / cfg.fridge.capacitance_j_per_c  # one opening: exactly 1 degC
    openings = gain / heat_c
    np.testing.assert_allclose(openings, np.round(openings), atol=1e-12)
    per_day = openings.sum() / 400
    assert per_day == pytest.approx(12, abs=3 * np.sqrt(12 / 400))  # Poisson, 3 sd
    hours = times.hour + times.minute / 60
    night = (hours < DOOR_HOURS[0]) | (hours >= DOOR_HOURS[1])
    assert not gain[night].any()
    again = door_openings_c(cfg, times)
    np.testing.assert_array_equal(gain, again)  # seeded


def _run(**sections):
    cfg = DAY.updated(**sections)
    return run_scenario(resolve_scenario(cfg, "mpc")).timeseries


def test_without_a_fridge_sensor_the_estimate_is_the_model_on_the_compressors_history():
    ts = _run(estimator={"fridge_sensor": False}, faults={"door_openings_per_day": 20})
    u = ts["plant_fridge_on"].to_numpy()
    t_house = ts["t_house_c"].to_numpy()
    want = [0.5 * (DAY.fridge.t_low_c + DAY.fridge.t_high_c)]  # the band's middle
    for k in range(len(ts) - 1):
        want.append(FR.a * want[-1] + FR.b_on_c * u[k] + FR.d * t_house[k])
    np.testing.assert_allclose(ts["est_t_fr_c"].to_numpy(), want, rtol=0, atol=1e-9)
    assert (ts["source"] != "safe_default").all()  # no reading to wait for
    # the doors warm the real fridge; the model does not know
    assert (ts["t_fr_c"] - ts["est_t_fr_c"]).iloc[-1] > 0.5


def test_without_a_battery_gauge_exact_meters_count_the_true_energy():
    ts = _run(estimator={"battery_sensor": False})
    np.testing.assert_allclose(ts["est_e_bat_wh"], ts["e_bat_wh"], rtol=0, atol=1e-6)


def test_a_drifting_meter_adds_its_error_until_the_battery_is_full_again():
    drift = 0.03
    ts = _run(estimator={"battery_sensor": False}, faults={"flow_meter_error_pct": 100 * drift})
    b = DAY.battery
    c, d = ts["plant_charge_wh"].to_numpy(), ts["plant_discharge_wh"].to_numpy()
    # counted: eta_c c (1 + drift) - d (1 - drift) / eta_d; true: eta_c c - d / eta_d
    step_error = b.eta_charge * c * drift + d * drift / b.eta_discharge
    full = ts["e_bat_next_wh"].to_numpy() >= b.capacity_wh - 1e-6
    want = np.zeros(len(ts))
    for k in range(1, len(ts)):
        want[k] = 0.0 if full[k - 1] else want[k - 1] + step_error[k - 1]
    got = (ts["est_e_bat_wh"] - ts["e_bat_wh"]).to_numpy()
    # the none estimator does not clip its mean, so the error is exactly the counted one
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    assert want.max() > 50  # it did drift


def test_the_anchor_is_a_reading_of_full_and_open_loop_between():
    est = MissingSensors(make_estimator(DAY), fridge_sensor=True, battery_sensor=False,
                         full_wh=DAY.battery.capacity_wh, start_wh=DAY.battery.capacity_wh)
    fc = Forecast(np.zeros(1), np.full(1, 28.0), np.zeros(1))
    t = pd.Timestamp("2017-09-11", tz="-05:00")
    first = est.estimate(Observation(t, 2.0, 123.0), fc)  # the gauge's 123 is not there
    assert (first.e_bat_wh, first.e_bat_source) == (DAY.battery.capacity_wh,
                                                     StateSource.MEASURED)
    served = Served(0, 0, charge_wh=0.0, discharge_wh=90.0)
    second = est.estimate(Observation(t, 2.0, 123.0, served=served), fc)
    assert second.e_bat_source is StateSource.OPEN_LOOP
    assert second.e_bat_wh == pytest.approx(DAY.battery.capacity_wh - 90.0 / 0.9)
    full = Served(0, 0, charge_wh=10.0, discharge_wh=0.0, battery_full=True)
    third = est.estimate(Observation(t, 2.0, 123.0, served=full), fc)
    assert (third.e_bat_wh, third.e_bat_source) == (DAY.battery.capacity_wh,
                                                     StateSource.MEASURED)


def test_the_door_statistics_an_estimator_is_tuned_with():
    """15 openings a day over the 15 daytime hours at 10 min: 1/6 an opening a step, each
    exactly 1 degC; the second moment of a Poisson count is lam (1 + lam)."""
    cfg = DAY.updated(faults={"door_openings_per_day": 15, "door_opening_heat_j": 8937.4})
    assert DOOR_HOURS[1] - DOOR_HOURS[0] == 15
    assert door_disturbance_sd_c(cfg) == pytest.approx(np.sqrt(7) / 6, rel=1e-12)
    assert door_disturbance_sd_c(DAY) == 0.0


def test_the_sensing_study_tabulates_every_configuration_and_resumes(tmp_path):
    spec = SensingSpec.quick()
    first = run_sensing(spec, tmp_path, Engine(workers=0))
    assert first.computed == 6 and len(first.rows) == 6
    table = {(e["sensing"], e["controller"]): e for e in first.summary["summary"]}
    assert set(table) == {(s, c) for s in QUICK for c in ("baseline", "mpc")}
    # the exact sensors: the estimate is the truth; noisy: about the sensor's 0.5 degC
    assert table[("exact", "mpc")]["est_t_fr_rmse_c_mean"] == 0.0
    noisy = table[("noisy", "mpc")]["est_t_fr_rmse_c_mean"]
    assert 0.4 < noisy < 0.6
    assert table[("noisy+kalman", "mpc")]["est_t_fr_rmse_c_mean"] < noisy
    md = (tmp_path / TABLE).read_text()
    assert sum(line.startswith("| ") for line in md.splitlines()) == 1 + 6  # header, rows
    doc = sensing_table(json.loads((tmp_path / RESULTS).read_text()))
    assert "1 days from 2017-09-11, seeds 0" in doc
    assert doc.count("| noisy+kalman |") == 2  # REPRODUCTION.md's block: both controllers
    again = run_sensing(spec, tmp_path, Engine(workers=0))
    assert (again.computed, again.skipped) == (0, 6)
    cols = ["key", "fridge_violation_h_per_day", "est_t_fr_rmse_c"]
    pd.testing.assert_frame_equal(again.rows[cols], first.rows[cols])


def test_a_gauge_less_battery_starts_from_its_stated_charge_not_from_full():
    """A battery that starts at 1500 Wh without a gauge: the count starts there (a
    statement, not a reading: OPEN_LOOP), never at full."""
    cfg = DAY.updated(battery={"initial_energy_wh": 1500.0},
                      estimator={"battery_sensor": False})
    fc = Forecast(np.zeros(1), np.full(1, 28.0), np.zeros(1))
    t = pd.Timestamp("2017-09-11", tz="-05:00")
    first = make_estimator(cfg).estimate(Observation(t, 2.0, float("nan")), fc)
    assert (first.e_bat_wh, first.e_bat_source) == (1500.0, StateSource.OPEN_LOOP)
    ts = run_scenario(resolve_scenario(cfg, "mpc")).timeseries
    np.testing.assert_allclose(ts["est_e_bat_wh"], ts["e_bat_wh"], rtol=0, atol=1e-6)
