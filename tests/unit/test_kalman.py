"""The ``kalman`` estimator against truths simulated here: consistency (NEES in its
chi-square band), accuracy (better than the raw sensor), the textbook step by hand,
dropouts and stale readings, exact readings, and the conventions it shares with the
``none`` estimator."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from scipy.stats import chi2

from resilient_hems.config import EstimatorConfig, EstimatorKind, FaultConfig, ScenarioConfig
from resilient_hems.estimate import make_estimator
from resilient_hems.estimate.base import EstimatorModel, estimator_model
from resilient_hems.estimate.kalman import KalmanEstimator
from resilient_hems.estimate.model import ModelEstimator
from resilient_hems.messages import Forecast, Observation, Served, StateSource
from resilient_hems.models.battery import BatteryParams
from resilient_hems.models.fridge import FridgeDynamics

T0 = pd.Timestamp("2024-07-01 00:00")
NAN = float("nan")
SENSOR_SD_C, SENSOR_SD_WH = 0.1, 8.0  # above the configured minima (0.05 degC, 5 Wh)


def _model(**changes) -> EstimatorModel:
    noise = {"fridge_sensor_sd_c": SENSOR_SD_C, "battery_sensor_sd_wh": SENSOR_SD_WH}
    return replace(estimator_model(ScenarioConfig()), **{**noise, **changes})


def _obs(k: int, t_fr: float, e_bat: float, served: Served | None = None, t_age: float = 0.0,
         e_age: float = 0.0) -> Observation:
    return Observation(time=T0 + pd.Timedelta(minutes=10 * k), t_fr_c=t_fr, e_bat_wh=e_bat,
                       t_fr_age_s=t_age, e_bat_age_s=e_age, served=served)


def _fc(t_house: float) -> Forecast:
    return Forecast(pv_wh=np.zeros(1), t_house_c=np.array([t_house]), secondary_wh=np.zeros(1))


def _simulate(model: EstimatorModel, cfg: EstimatorConfig, runs: int, steps: int,
              dropout: float, seed: int, q_sd: tuple[float, float] | None = None,
              r_sd: tuple[float, float] | None = None) -> dict[str, np.ndarray]:
    """``runs`` independent houses over ``steps`` steps: the truth by the models with process
    noise (sd ``q_sd``, default the configured one), readings with noise (sd ``r_sd``,
    default the sensor's), a reading missing (NaN) with probability ``dropout`` after the
    first; each house filtered by its own estimator. Arrays [run, step]."""
    rng = np.random.default_rng(seed)
    f, b = model.fridge, model.battery
    q_t, q_e = q_sd or (cfg.fridge_process_sd_c, cfg.battery_process_sd_wh)
    r_t, r_e = r_sd or (SENSOR_SD_C, SENSOR_SD_WH)
    out = {name: np.empty((runs, steps)) for name in
           ("t", "z_t", "x_t", "sd_t", "e", "z_e", "x_e", "sd_e")}
    for run in range(runs):
        est = KalmanEstimator(model, cfg)
        t, e = rng.uniform(1.0, 4.0), rng.uniform(2000.0, 3400.0)
        served = None
        for k in range(steps):
            z_t = t + r_t * rng.standard_normal()
            z_e = e + r_e * rng.standard_normal()
            if k and rng.random() < dropout:
                z_t = NAN
            if k and rng.random() < dropout:
                z_e = NAN
            t_house = rng.uniform(18.0, 30.0)
            s = est.estimate(_obs(k, z_t, z_e, served), _fc(t_house))
            for name, value in (("t", t), ("z_t", z_t), ("x_t", s.t_fr_c), ("sd_t", s.t_fr_sd_c),
                                ("e", e), ("z_e", z_e), ("x_e", s.e_bat_wh),
                                ("sd_e", s.e_bat_sd_wh)):
                out[name][run, k] = value
            # the step served: a thermostat on the true temperature, random battery flows that
            # keep it about half full (inputs known to the filter may depend on the truth)
            u = int(t > 2.5)
            charging = rng.random() < (0.8 if e < 0.5 * b.e_hi_wh else 0.2)
            charge, discharge = ((rng.uniform(0, b.charge_limit_wh), 0.0) if charging
                                 else (0.0, rng.uniform(0, b.discharge_limit_wh)))
            served = Served(fridge_on=u, secondary_on=1, charge_wh=charge,
                            discharge_wh=discharge)
            t = f.a * t + f.b_on_c * u + f.d * t_house + q_t * rng.standard_normal()
            e = (e + b.eta_charge * charge - discharge / b.eta_discharge
                 + q_e * rng.standard_normal())
    assert np.all((out["e"] > 500) & (out["e"] < b.e_hi_wh - 500))  # far from the clip
    return out


def _chi2_band(n: int) -> tuple[float, float]:
    lo, hi = chi2.ppf([0.025, 0.975], n)
    return lo / n, hi / n


def test_nees_of_both_filters_lies_in_the_chi2_band():
    """The error at the last step of N independent runs (with 20 % of the readings missing)
    is N(0, P) for a consistent filter, so the mean NEES over the N is chi2(N) / N. (The
    steps of one run are not used: their errors are correlated, their sum is not chi2.)"""
    n = 400
    sim = _simulate(_model(), EstimatorConfig(), runs=n, steps=30, dropout=0.2, seed=7)
    lo, hi = _chi2_band(n)
    for x, truth, sd in (("x_t", "t", "sd_t"), ("x_e", "e", "sd_e")):
        nees = np.mean(((sim[x][:, -1] - sim[truth][:, -1]) / sim[sd][:, -1]) ** 2)
        assert lo < nees < hi, (x, nees, lo, hi)


def test_filter_rmse_is_below_the_raw_sensors():
    sim = _simulate(_model(), EstimatorConfig(), runs=2, steps=600, dropout=0.0, seed=11)
    for x, z, truth in (("x_t", "z_t", "t"), ("x_e", "z_e", "e")):
        rmse_filter = np.sqrt(np.mean((sim[x][:, 5:] - sim[truth][:, 5:]) ** 2))
        rmse_sensor = np.sqrt(np.mean((sim[z][:, 5:] - sim[truth][:, 5:]) ** 2))
        assert rmse_filter < 0.8 * rmse_sensor, (x, rmse_filter, rmse_sensor)


def test_one_step_by_the_textbook():
    """From x = z0, P = R: predict x- = a x + b u + d T_house, P- = a^2 P + Q (fridge) and
    x- = x + eta_c c - d / eta_dc, P- = P + Q (battery); then K = P- / (P- + R),
    x = x- + K (z - x-), P = (1 - K) P-. Numbers chosen to be done by hand."""
    model = EstimatorModel(
        fridge=FridgeDynamics(a=0.5, b_on_c=-2.0, d=0.5, energy_on_wh=40.0),
        battery=BatteryParams(e_lo_wh=0.0, e_hi_wh=5000.0, charge_limit_wh=200.0,
                              discharge_limit_wh=200.0, eta_charge=0.8, eta_discharge=0.5),
        t_lo_c=0.0, t_hi_c=4.0, max_age_s=300.0,
        fridge_sensor_sd_c=1.0,  # above its minimum: R = 1
        battery_sensor_sd_wh=0.0,  # below its minimum (10): R = 100
    )
    cfg = EstimatorConfig(fridge_process_sd_c=0.5, battery_process_sd_wh=10.0,
                          min_fridge_sensor_sd_c=0.05, min_battery_sensor_sd_wh=10.0)
    est = KalmanEstimator(model, cfg)
    s0 = est.estimate(_obs(0, 4.0, 1000.0), _fc(20.0))
    assert (s0.t_fr_c, s0.t_fr_sd_c, s0.e_bat_wh, s0.e_bat_sd_wh) == (4.0, 1.0, 1000.0, 10.0)
    served = Served(fridge_on=1, secondary_on=0, charge_wh=100.0, discharge_wh=20.0)
    s1 = est.estimate(_obs(1, 13.0, 1100.0, served), _fc(25.0))
    # fridge: x- = 0.5*4 - 2 + 0.5*20 = 10, P- = 0.25*1 + 0.25 = 0.5, K = 0.5/1.5 = 1/3
    assert s1.t_fr_c == pytest.approx(10.0 + (13.0 - 10.0) / 3)  # 11
    assert s1.t_fr_sd_c ** 2 == pytest.approx((1 - 1 / 3) * 0.5)  # 1/3
    # battery: x- = 1000 + 0.8*100 - 20/0.5 = 1040, P- = 100 + 100 = 200, K = 200/300
    assert s1.e_bat_wh == pytest.approx(1040.0 + (1100.0 - 1040.0) * 2 / 3)  # 1080
    assert s1.e_bat_sd_wh ** 2 == pytest.approx((1 - 2 / 3) * 200.0)  # 200/3
    assert s1.t_fr_source is s1.e_bat_source is StateSource.MEASURED
    assert (s1.t_fr_steps_unread, s1.e_bat_steps_unread) == (0, 0)


def test_missing_and_stale_readings_are_predicted_over_then_a_reading_shrinks_the_sd():
    model, cfg = _model(), EstimatorConfig()
    f, b = model.fridge, model.battery
    q_t, q_e = cfg.fridge_process_sd_c ** 2, cfg.battery_process_sd_wh ** 2
    est = KalmanEstimator(model, cfg)
    prev = est.estimate(_obs(0, 3.0, 3000.0), _fc(22.0))
    x_t, p_t, x_e, p_e, t_house = 3.0, SENSOR_SD_C ** 2, 3000.0, SENSOR_SD_WH ** 2, 22.0
    stale = model.max_age_s + 1.0
    bad = [  # (fridge reading, its age, battery reading, its age): none to be assimilated
        (NAN, 0.0, NAN, 0.0),  # dropouts
        (NAN, 0.0, NAN, 0.0),
        (30.0, stale, 100.0, stale),  # stale, and far from the truth
        (3.0, stale, 3000.0, stale),
        (99.0, 0.0, -50.0, 0.0),  # out of range
    ]
    served = Served(fridge_on=1, secondary_on=1, charge_wh=50.0, discharge_wh=10.0)
    for k, (z_t, age_t, z_e, age_e) in enumerate(bad, start=1):
        s = est.estimate(_obs(k, z_t, z_e, served, age_t, age_e), _fc(20.0 + k))
        x_t, p_t = f.a * x_t + f.b_on_c + f.d * t_house, f.a ** 2 * p_t + q_t
        x_e, p_e = x_e + b.eta_charge * 50.0 - 10.0 / b.eta_discharge, p_e + q_e
        t_house = 20.0 + k
        assert s.t_fr_source is s.e_bat_source is StateSource.MODEL
        assert (s.t_fr_steps_unread, s.e_bat_steps_unread) == (k, k)
        assert s.t_fr_c == pytest.approx(x_t) and s.t_fr_sd_c == pytest.approx(math.sqrt(p_t))
        assert s.e_bat_wh == pytest.approx(x_e) and s.e_bat_sd_wh == pytest.approx(math.sqrt(p_e))
        # below its steady state Q / (1 - a^2) the fridge's variance grows; the battery's always
        assert s.t_fr_sd_c > prev.t_fr_sd_c and s.e_bat_sd_wh > prev.e_bat_sd_wh
        prev = s
    s = est.estimate(_obs(len(bad) + 1, 2.0, 3100.0, served), _fc(20.0))
    assert s.t_fr_source is s.e_bat_source is StateSource.MEASURED
    assert (s.t_fr_steps_unread, s.e_bat_steps_unread) == (0, 0)
    assert s.t_fr_sd_c < min(SENSOR_SD_C, math.sqrt(f.a ** 2 * p_t + q_t))
    assert s.e_bat_sd_wh < min(SENSOR_SD_WH, math.sqrt(p_e + q_e))


def test_exact_readings_with_a_tiny_sensor_minimum_are_followed():
    """The sensor exact (its noise 0) and the floor tiny: whatever the model's error (here
    six and ten times the configured one), the estimate is the reading."""
    model = _model(fridge_sensor_sd_c=0.0, battery_sensor_sd_wh=0.0)
    cfg = EstimatorConfig(min_fridge_sensor_sd_c=0.001, min_battery_sensor_sd_wh=0.01)
    sim = _simulate(model, cfg, runs=1, steps=200, dropout=0.0, seed=3, q_sd=(0.3, 20.0),
                    r_sd=(0.0, 0.0))
    np.testing.assert_allclose(sim["x_t"], sim["t"], rtol=0, atol=1e-3)
    np.testing.assert_allclose(sim["x_e"], sim["e"], rtol=0, atol=1e-2)
    assert np.all(sim["sd_t"] <= 0.001 + 1e-12) and np.all(sim["sd_e"] <= 0.01 + 1e-12)


def test_without_readings_it_is_the_none_estimator():
    """Before any reading: the prior (the band's middle, sd half the band) and the battery
    unseen; the prior then propagated by the model, as the ``none`` estimator does."""
    model, cfg = _model(), EstimatorConfig()
    kalman, none = KalmanEstimator(model, cfg), ModelEstimator(model, cfg)
    served = None
    for k in range(6):
        obs, fc = _obs(k, NAN, NAN, served), _fc(20.0 + k)
        got, want = kalman.estimate(obs, fc), none.estimate(obs, fc)
        assert got.t_fr_c == pytest.approx(want.t_fr_c)
        assert got.t_fr_sd_c == pytest.approx(want.t_fr_sd_c)
        assert (got.t_fr_source, got.t_fr_steps_unread) == (want.t_fr_source,
                                                              want.t_fr_steps_unread)
        assert math.isnan(got.e_bat_wh) and math.isnan(got.e_bat_sd_wh)
        assert (got.e_bat_source, got.e_bat_steps_unread) == (StateSource.UNSEEN, k + 1)
        if k == 0:
            assert (got.t_fr_c, got.t_fr_sd_c) == (2.0, 2.0)  # band 0..4 degC
            assert got.t_fr_source is StateSource.PRIOR
        else:
            assert got.t_fr_source is StateSource.MODEL
        served = Served(fridge_on=k % 2, secondary_on=1, charge_wh=20.0, discharge_wh=0.0)


def test_first_reading_initialises_at_the_reading_not_blended_with_the_prior():
    est = KalmanEstimator(_model(), EstimatorConfig())
    served = Served(fridge_on=0, secondary_on=1, charge_wh=0.0, discharge_wh=0.0)
    est.estimate(_obs(0, NAN, NAN), _fc(25.0))
    est.estimate(_obs(1, NAN, NAN, served), _fc(25.0))
    s = est.estimate(_obs(2, 9.0, 4000.0, served), _fc(25.0))  # a warm fridge
    assert (s.t_fr_c, s.t_fr_sd_c) == (9.0, pytest.approx(SENSOR_SD_C))
    assert (s.e_bat_wh, s.e_bat_sd_wh) == (4000.0, pytest.approx(SENSOR_SD_WH))
    assert s.measured


def test_without_what_was_served_the_state_is_lost_and_the_next_reading_restarts_it():
    model = _model()
    est = KalmanEstimator(model, EstimatorConfig())
    served = Served(fridge_on=1, secondary_on=1, charge_wh=30.0, discharge_wh=0.0)
    est.estimate(_obs(0, 3.0, 3000.0), _fc(25.0))
    est.estimate(_obs(1, 3.1, 3020.0, served), _fc(25.0))
    s = est.estimate(_obs(2, NAN, NAN, None), _fc(25.0))  # meters silent, no readings
    assert (s.t_fr_c, s.t_fr_source, s.t_fr_steps_unread) == (model.prior_c,
                                                             StateSource.PRIOR, 1)
    assert math.isnan(s.e_bat_wh) and s.e_bat_source is StateSource.UNSEEN
    s = est.estimate(_obs(3, 5.0, 2500.0, served), _fc(25.0))
    assert (s.t_fr_c, s.e_bat_wh) == (5.0, 2500.0)
    assert (s.t_fr_sd_c, s.e_bat_sd_wh) == (pytest.approx(SENSOR_SD_C),
                                            pytest.approx(SENSOR_SD_WH))


def test_reported_battery_is_clipped_to_capacity_but_the_filter_state_is_not():
    model = _model()
    e_hi, eta_dc = model.battery.e_hi_wh, model.battery.eta_discharge
    est = KalmanEstimator(model, EstimatorConfig())
    s = est.estimate(_obs(0, 3.0, 1.04 * e_hi), _fc(25.0))  # valid: up to 5 % above capacity
    assert s.e_bat_wh == e_hi and s.e_bat_sd_wh == pytest.approx(SENSOR_SD_WH)
    served = Served(fridge_on=0, secondary_on=1, charge_wh=0.0, discharge_wh=300.0)
    s = est.estimate(_obs(1, 3.0, NAN, served), _fc(25.0))
    assert s.e_bat_wh == pytest.approx(1.04 * e_hi - 300.0 / eta_dc)  # below e_hi


def test_make_estimator_builds_it_with_the_scenarios_noise():
    cfg = ScenarioConfig(estimator=EstimatorConfig(kind=EstimatorKind.KALMAN),
                         faults=FaultConfig(sensor_noise_c=0.2, sensor_noise_wh=1.0))
    est = make_estimator(cfg)
    assert isinstance(est, KalmanEstimator)
    assert est.fridge_noise_var_c2 == pytest.approx(0.2 ** 2)  # above the minimum
    assert est.battery_noise_var_wh2 == pytest.approx(cfg.estimator.min_battery_sensor_sd_wh ** 2)
