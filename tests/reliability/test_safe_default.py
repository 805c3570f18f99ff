"""The supervisor's safe default: with a reading lost for longer than the estimator may
cover (or from the first step), the compressor follows a one-step-ahead thermostat on the
fridge model, the secondary loads stay off and the battery is not drawn on for them.

Expectations are independent of the supervisor's code: the model estimate is checked
against a recursion written out here, and, since the simulated plant *is* the model and the
default prior (the band's middle) is the default initial temperature, against the plant's
true temperature; violation is compared with the clean baseline's."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from resilient_hems.config import ScenarioConfig, SupervisorConfig
from resilient_hems.control.baseline import BaselineController
from resilient_hems.control.factory import make_controller, resolve
from resilient_hems.control.mpc.problem import controller_model
from resilient_hems.control.supervisor import Supervisor, safe_cooling
from resilient_hems.estimate import ModelEstimator, make_estimator
from resilient_hems.estimate.base import estimator_model
from resilient_hems.exogenous import Exogenous, build_exogenous
from resilient_hems.forecast.perfect import PerfectForecaster
from resilient_hems.messages import (
    Command,
    DecisionSource,
    Forecast,
    Observation,
    Served,
    SolveStatus,
)
from resilient_hems.metrics import run_metrics
from resilient_hems.sim.loop import SimClock, run_closed_loop, run_loop
from resilient_hems.sim.plant import PlantStep, SimulatedPlant
from resilient_hems.sim.record import FrameSink

DAY = ScenarioConfig().updated(simulation={"days": 1.0})
WEEK = ScenarioConfig()
MODEL = controller_model(DAY)
A, B, D = MODEL.fridge.a, MODEL.fridge.b_on_c, MODEL.fridge.d
T_LO, T_HI = MODEL.t_lo_c, MODEL.t_hi_c
NAN = float("nan")


def recursion(t0: float, u_fr: np.ndarray, t_house: np.ndarray) -> np.ndarray:
    """T(k+1) = a T(k) + b u(k) + d T_house(k) from T(0) = t0, written out by hand:
    the temperature at the start of every step, and one more at the end."""
    t = [t0]
    for u, th in zip(u_fr, t_house, strict=True):
        t.append(A * t[-1] + B * float(u) + D * float(th))
    return np.array(t)


class Blind:
    """A plant whose fridge and/or battery readings are all lost."""

    def __init__(self, plant: SimulatedPlant, fridge: bool, battery: bool):
        self.plant, self.fridge, self.battery = plant, fridge, battery

    def observe(self, now: pd.Timestamp) -> Observation:
        obs = self.plant.observe(now)
        return replace(obs, t_fr_c=NAN if self.fridge else obs.t_fr_c,
                       e_bat_wh=NAN if self.battery else obs.e_bat_wh)

    def apply(self, command: Command, now: pd.Timestamp) -> PlantStep:
        return self.plant.apply(command, now)


def _violation(cfg: ScenarioConfig, ts: pd.DataFrame) -> float:
    return run_metrics(ts, cfg.simulation.step_s, T_LO, T_HI)["fridge_violation_h_per_day"]


def _blind_run(cfg: ScenarioConfig, exo: Exogenous, kind: str, fridge: bool, battery: bool
               ) -> pd.DataFrame:
    sink = FrameSink()
    run_loop(Blind(SimulatedPlant.of(cfg, exo), fridge, battery),
             PerfectForecaster(exo, cfg.controller.horizon_steps), make_estimator(cfg),
             make_controller(resolve(cfg, kind)),
             SimClock(exo.times[:exo.n_steps], cfg.simulation.step_s), sink)
    return sink.frame()


@pytest.fixture(scope="module")
def day():
    exo = build_exogenous(DAY)
    clean = run_closed_loop(DAY, make_controller(resolve(DAY, "baseline")), exo)
    return exo, _violation(DAY, clean)


@pytest.fixture(scope="module")
def week():
    exo = build_exogenous(WEEK)
    clean = run_closed_loop(WEEK, make_controller(resolve(WEEK, "baseline")), exo)
    return exo, _violation(WEEK, clean)


# --- the rule ------------------------------------------------------------------------------

@settings(max_examples=300, deadline=None)
@given(t=st.floats(-30.0, T_LO), t_house=st.floats(-10.0, 45.0), was_on=st.integers(0, 1))
def test_the_compressor_never_runs_at_or_below_the_lower_limit(t, t_house, was_on):
    assert safe_cooling(t, was_on, t_house, MODEL) == 0


@settings(max_examples=300, deadline=None)
@given(t=st.floats(T_LO, T_HI), t_house=st.floats(0.0, 45.0), was_on=st.integers(0, 1))
def test_the_modelled_fridge_never_leaves_the_band(t, t_house, was_on):
    """One compressor step moves the paper's fridge by |b| = 3.8 degC, less than the 4-degC
    band, so from anywhere in the band the rule has a command that stays in it."""
    assert -B < T_HI - T_LO
    u = safe_cooling(t, was_on, t_house, MODEL)
    assert T_LO - 1e-12 <= A * t + B * u + D * t_house <= T_HI + 1e-12


def test_the_rule_is_a_thermostat_one_step_ahead():
    th = 28.0
    warm = (T_HI - D * th) / A + 0.01  # one step off would end just above t_hi
    assert safe_cooling(warm, 0, th, MODEL) == 1
    assert safe_cooling(warm - 0.02, 0, th, MODEL) == 0  # ends just inside: keep the latch
    assert safe_cooling(warm - 0.02, 1, th, MODEL) == 1
    cold = (T_LO - B - D * th) / A - 0.01  # one step on would end just below t_lo
    assert safe_cooling(cold, 1, th, MODEL) == 0


# --- the estimate ----------------------------------------------------------------------------

def _served(decision) -> Served:
    """What a plant that carries out every command serves (the fridge is what the estimate
    follows; the battery's flows do not matter to these tests)."""
    return Served(fridge_on=decision.command.u_fr, secondary_on=0, charge_wh=0.0,
                  discharge_wh=0.0)


def _steps(sup: Supervisor, exo: Exogenous, readings: list[tuple[float, float]]):
    """Each step's decision and the estimate it was made from, the estimator told what was
    served the step before."""
    forecaster = PerfectForecaster(exo, DAY.controller.horizon_steps)
    estimator = make_estimator(DAY)
    out = []
    for k, (t, e) in enumerate(readings):
        served = _served(out[-1][0]) if out else None
        obs = Observation(time=exo.times[k], t_fr_c=t, e_bat_wh=e, served=served)
        fc = forecaster.forecast(exo.times[k], obs)
        estimate = estimator.estimate(obs, fc)
        out.append((sup.decide(obs, fc, estimate), (estimate.t_fr_c, estimate.e_bat_wh)))
    return out


def test_with_no_reading_ever_the_estimate_is_the_model_from_the_band_middle(day):
    exo, _ = day
    steps = _steps(make_controller(resolve(DAY, "baseline")), exo, [(NAN, NAN)] * 144)
    u = np.array([d.command.u_fr for d, _ in steps])
    want = recursion(0.5 * (T_LO + T_HI), u, exo.t_house_c[:144])
    got = np.array([s[0] for _, s in steps])
    np.testing.assert_allclose(got, want[:-1], rtol=0, atol=1e-12)
    assert all(math.isnan(s[1]) for _, s in steps)  # the battery is never made up
    for d, _ in steps:
        assert d.source is DecisionSource.SAFE_DEFAULT
        assert d.status is SolveStatus.NO_MEASUREMENT and d.estimated_state
        assert d.command.u_s == 0 and d.command.charge == 1
        assert "battery not seen" in d.status_detail
    assert steps[0][0].status_detail.startswith("fridge prior 2.00 degC")
    assert steps[1][0].status_detail.startswith("fridge model estimate")
    assert ((want >= T_LO) & (want <= T_HI)).all()  # the modelled fridge stays in band
    assert not (u[want[:-1] <= T_LO]).any()
    assert 0 < u.sum() < 144 / 2  # it does cycle


def test_after_a_reading_the_estimate_goes_on_from_it_through_the_safe_default(day):
    """A reading at step 0, then none: 6 steps estimated for the controller, then the safe
    default, and one recursion from the reading through all of them."""
    exo, _ = day
    readings = [(3.0, 4000.0)] + [(NAN, 4000.0)] * 29
    steps = _steps(make_controller(resolve(DAY, "baseline")), exo, readings)
    sources = [d.source for d, _ in steps]
    assert sources == [DecisionSource.BASELINE] * 7 + [DecisionSource.SAFE_DEFAULT] * 23
    u = np.array([d.command.u_fr for d, _ in steps])
    want = recursion(3.0, u, exo.t_house_c[:30])
    np.testing.assert_allclose([s[0] for _, s in steps], want[:-1], rtol=0, atol=1e-12)
    safe = [d for d, _ in steps[7:]]
    assert all(d.status_detail.endswith("battery measured") for d in safe)
    assert not (u[7:][want[7:-1] <= T_LO]).any()


def test_a_visible_battery_that_cannot_carry_the_compressor_is_not_asked_to(day):
    """Night, no PV, the battery at its lower limit: the rule wants cooling, but the run
    would brown out, and the estimate must not count a run that did not happen."""
    exo, _ = day
    model = controller_model(DAY)
    sup = Supervisor(inner=BaselineController(model), model=model, horizon=144,
                     steps_per_day=144, limits=SupervisorConfig(max_estimate_steps=0))
    estimator = ModelEstimator(estimator_model(DAY, prior_t_fr_c=3.9))
    night = Forecast(np.zeros(144), np.full(144, 30.0), np.zeros(144))
    obs = Observation(time=exo.times[0], t_fr_c=NAN, e_bat_wh=model.battery.e_lo_wh)
    assert safe_cooling(3.9, 0, 30.0, model) == 1
    first = estimator.estimate(obs, night)
    empty = sup.decide(obs, night, first)
    assert empty.source is DecisionSource.SAFE_DEFAULT and empty.command.u_fr == 0
    assert (first.t_fr_c, first.e_bat_wh) == (3.9, model.battery.e_lo_wh)
    obs = replace(obs, e_bat_wh=4000.0, served=_served(empty))
    second = estimator.estimate(obs, night)
    full = sup.decide(obs, night, second)
    # propagated without the run that was not commanded; charged, it cools now
    assert second.t_fr_c == pytest.approx(A * 3.9 + D * 30.0, abs=1e-12)
    assert full.source is DecisionSource.SAFE_DEFAULT and full.command.u_fr == 1


# --- closed loop: never worse than the clean baseline --------------------------------------

@pytest.mark.parametrize("kind", ["baseline", "mpc"])
def test_total_sensor_loss_for_a_day(day, kind):
    exo, clean = day
    cfg = DAY.updated(faults={"sensor_dropout_rate": 1.0})
    ts = run_closed_loop(cfg, make_controller(resolve(cfg, kind)), exo)
    _check_total_loss(cfg, ts, clean)


@pytest.mark.parametrize("kind", ["baseline", "mpc"])
def test_total_sensor_loss_for_the_week(week, kind):
    exo, clean = week
    cfg = WEEK.updated(faults={"sensor_dropout_rate": 1.0})
    ts = run_closed_loop(cfg, make_controller(resolve(cfg, kind)), exo)
    _check_total_loss(cfg, ts, clean)


def _check_total_loss(cfg: ScenarioConfig, ts: pd.DataFrame, clean: float) -> None:
    assert ts["measured_t_fr_c"].isna().all() and ts["measured_e_bat_wh"].isna().all()
    assert (ts["source"] == "safe_default").all()
    assert (ts["cmd_u_s"] == 0).all()
    u, th = ts["cmd_u_fr"].to_numpy(), ts["t_house_c"].to_numpy()
    est = recursion(0.5 * (T_LO + T_HI), u, th)
    assert not (u[est[:-1] <= T_LO]).any()
    # the plant is the model and the prior is its initial state: the estimate is the truth
    # as long as every commanded run was powered
    assert (ts["plant_fridge_on"] == ts["cmd_u_fr"]).all()
    np.testing.assert_allclose(est[:-1], ts["t_fr_c"], rtol=0, atol=1e-9)
    assert _violation(cfg, ts) <= clean
    assert _violation(cfg, ts) == 0.0


def test_only_the_battery_reading_lost(day):
    exo, clean = day
    for kind in ("baseline", "mpc"):
        ts = _blind_run(DAY, exo, kind, fridge=False, battery=True)
        assert (ts["source"] == "safe_default").all() and (ts["cmd_u_s"] == 0).all()
        # the compressor follows the rule on the reading, latched on the last command
        was = np.concatenate(([0], ts["cmd_u_fr"].to_numpy()[:-1]))
        want = [safe_cooling(t, int(w), th, MODEL) for t, w, th in
                zip(ts["measured_t_fr_c"], was, ts["t_house_c"], strict=True)]
        assert ts["cmd_u_fr"].tolist() == want
        assert _violation(DAY, ts) <= clean


def test_only_the_fridge_reading_lost(day):
    """No reading to start from, so the safe default from the first step, and it holds
    (an estimate that never saw a reading is not handed to the MPC)."""
    exo, clean = day
    ts = _blind_run(DAY, exo, "mpc", fridge=True, battery=False)
    assert (ts["source"] == "safe_default").all() and (ts["cmd_u_s"] == 0).all()
    assert _violation(DAY, ts) <= clean


@pytest.mark.parametrize("kind", ["baseline", "mpc"])
@pytest.mark.parametrize("rate", [0.3, 0.7])
def test_intermittent_dropouts(day, kind, rate):
    exo, clean = day
    cfg = DAY.updated(faults={"sensor_dropout_rate": rate, "seed": 11})
    ts = run_closed_loop(cfg, make_controller(resolve(cfg, kind)), exo)
    assert ts["measured_t_fr_c"].isna().mean() == pytest.approx(rate, abs=0.15)
    safe = ts[ts["source"] == "safe_default"]
    assert (safe["cmd_u_s"] == 0).all()
    assert _violation(cfg, ts) <= clean
