"""The loop's parts: one physics for the plant, the controller model and the DP; the loop
with any plant; the step-record schema and its sinks; a year-round start on the bundled
year; one registry of controller variants."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.factory import VARIANTS, make_controller, resolve
from resilient_hems.control.mpc.dp.grid import actions as _actions
from resilient_hems.control.mpc.dp.grid import successor
from resilient_hems.control.mpc.problem import HorizonInputs, controller_model, simulate_model
from resilient_hems.estimate import make_estimator
from resilient_hems.exogenous import build_exogenous
from resilient_hems.forecast.perfect import PerfectForecaster
from resilient_hems.messages import Command, Decision, DecisionSource, Observation
from resilient_hems.metrics import run_metrics
from resilient_hems.models.battery import bus_step_wh
from resilient_hems.models.fridge import next_temperature_c
from resilient_hems.sim.loop import SimClock, run_loop
from resilient_hems.sim.plant import PlantStep, SimulatedPlant, plant_params, plant_step
from resilient_hems.sim.record import Col, FrameSink, ParquetSink, check_schema
from resilient_hems.studies.scenario import resolve_scenario, run_scenario
from resilient_hems.weather import WeatherPadding

DAY = ScenarioConfig().updated(simulation={"days": 1.0})
MODEL = controller_model(DAY)


@settings(max_examples=200, deadline=None)
@given(e=st.floats(1080.0, 5400.0), t=st.floats(-5.0, 30.0), pv=st.floats(0.0, 400.0),
       t_house=st.floats(15.0, 40.0), u_fr=st.integers(0, 1), u_s=st.integers(0, 1),
       fast=st.booleans())
def test_plant_and_controller_model_take_the_same_step(e, t, pv, t_house, u_fr, u_s, fast):
    """Where the plant does not limit (no shortfall, within the discharge cap), the plant and
    the loss-aware controller model land on the same state to the last bit."""
    sec = 51.33
    p = plant_params(DAY)
    cmd = Command(u_fr=u_fr, u_s=u_s, charge=1, rate=2.0 if fast else 1.0)
    res = plant_step(t, e, cmd, pv, t_house, sec, p)
    inp = HorizonInputs(t, e, np.array([pv]), np.array([t_house]), np.array([sec]))
    _, t1, e1, ok = simulate_model(MODEL, inp, np.array([u_fr]), np.array([u_s]),
                                   np.array([fast]))
    assert res.t_fr_c == next_temperature_c(t, res.fridge_on, t_house, p.fridge)
    if not res.shortfall:
        assert t1[0] == res.t_fr_c
        if ok[0]:
            assert e1[0] == res.e_bat_wh


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**31), paper=st.booleans())
def test_dp_action_steps_are_the_battery_step(seed, paper):
    """Every action the DP enumerates moves the battery by what ``bus_step_wh`` says, on
    random states, in the vectorised delta (away from e_hi, where the DP clips separately)
    and in the exact successor its forward pass uses."""
    rng = np.random.default_rng(seed)
    cfg = DAY.updated(controller={"controller_model": "paper"}) if paper else DAY
    model = controller_model(cfg)
    n = model.n
    inp = HorizonInputs(3.0, 3000.0, rng.uniform(0, 400, n) * (rng.random(n) < 0.5),
                        np.full(n, 29.0), np.where(rng.random(n) < 0.5, 51.33, 0.0))
    b = model.battery
    for k, stage in enumerate(_actions(model, inp)):
        for a in stage:
            e = float(rng.uniform(b.e_lo_wh, b.e_hi_wh))
            e_next, _ = bus_step_wh(e, a[3], a[4], b)
            assert successor(model, a, e, k)[0] == e_next
            if e + a[5] < b.e_hi_wh - 1e-6:
                assert e + a[5] == pytest.approx(e_next, abs=1e-9)


class ScriptedPlant:
    """A plant that is not the simulator: fixed readings, records what it was told."""

    def __init__(self, exo):
        self.inner, self.told = SimulatedPlant.of(DAY, exo), []

    def observe(self, now):
        return self.inner.observe(now)

    def apply(self, command: Command, now) -> PlantStep:
        self.told.append((now, command))
        return self.inner.apply(command, now)


class AlwaysOn:
    name = "always_on"

    def decide(self, obs: Observation, forecast, estimate):
        assert forecast.time == obs.time and len(forecast) == DAY.controller.horizon_steps
        return Decision(command=Command(u_fr=1, u_s=0), source=DecisionSource.BASELINE)


@pytest.fixture(scope="module")
def exo():
    return build_exogenous(DAY)


def test_run_loop_drives_any_plant_step_by_step(exo):
    plant, sink = ScriptedPlant(exo), FrameSink()
    times = exo.times[:6]
    seen = []
    run_loop(plant, PerfectForecaster(exo, DAY.controller.horizon_steps), make_estimator(DAY),
             AlwaysOn(), SimClock(times, 600), sink, progress=lambda k, n: seen.append((k, n)))
    assert [t for t, _ in plant.told] == list(times)
    assert seen == [(k, 6) for k in range(1, 7)]
    frame = check_schema(sink.frame())
    assert list(frame.columns) == [c.value for c in Col]
    assert (frame[Col.CMD_U_FR.value] == 1).all()
    # the state of one step is the next step's start
    np.testing.assert_array_equal(frame[Col.T_FR_C.value].to_numpy()[1:],
                                  frame[Col.T_FR_NEXT_C.value].to_numpy()[:-1])


def test_parquet_sink_keeps_finished_parts_and_reads_back_the_frame(exo, tmp_path):
    folder = tmp_path / "steps"
    sink = ParquetSink(folder, every=50)
    run_loop(SimulatedPlant.of(DAY, exo), PerfectForecaster(exo, 144), make_estimator(DAY),
             AlwaysOn(), SimClock(exo.times[:120], 600), sink)
    parts = sorted(p.name for p in folder.iterdir())
    assert parts == ["part-00000.parquet", "part-00001.parquet", "part-00002.parquet"]
    back = pd.read_parquet(folder)
    pd.testing.assert_frame_equal(back, sink.frame(), check_freq=False)
    assert len(pd.read_parquet(folder / "part-00000.parquet")) == 50


def test_metrics_need_the_whole_schema(exo):
    ts = run_scenario(resolve_scenario(DAY, "baseline"), exogenous=exo).timeseries
    with pytest.raises(ValueError, match="plant_fridge_on"):
        run_metrics(ts.drop(columns=["plant_fridge_on"]), 600, 0.0, 4.0)


def test_the_schema_is_checked_once_a_run(exo, monkeypatch):
    import resilient_hems.metrics as metrics_module
    import resilient_hems.sim.loop as loop_module

    calls = []

    def counting(frame):
        calls.append(len(frame))
        return check_schema(frame)

    monkeypatch.setattr(metrics_module, "check_schema", counting)
    monkeypatch.setattr(loop_module, "check_schema", counting, raising=False)
    run_scenario(resolve_scenario(DAY, "baseline"), exogenous=exo)
    assert calls == [144]


def test_the_record_says_whether_the_fridge_could_have_had_power(exo):
    ts = run_scenario(resolve_scenario(DAY, "baseline"), exogenous=exo).timeseries
    available = ts[Col.PLANT_FRIDGE_POWER_AVAILABLE.value]
    assert str(available.dtype) == "int64" and set(available.unique()) <= {0, 1}
    assert (ts[Col.PLANT_FRIDGE_ON.value] <= available).all()


def test_run_scenario_is_a_pure_function_of_its_inputs(exo):
    run = resolve_scenario(DAY, "baseline")
    a, b = run_scenario(run), run_scenario(run, exogenous=exo)
    pd.testing.assert_frame_equal(a.timeseries, b.timeseries)
    assert a.metrics == b.metrics
    assert all(not isinstance(v, dict | list) for v in a.metrics.values())  # flat


def test_a_december_start_runs_on_the_bundled_year_at_10_min():
    cfg = ScenarioConfig().updated(
        weather={"path": "gainesville_2017_15min.csv.gz", "fill_gaps": True},
        simulation={"start": "2017-12-31T00:00:00-05:00", "days": 1.0})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = run_scenario(resolve_scenario(cfg, "mpc"))
    padding = [w for w in caught if issubclass(w.category, WeatherPadding)]
    assert len(padding) == 1 and "one year earlier" in str(padding[0].message)
    ts = result.timeseries
    assert len(ts) == 144 and ts.index[-1] == pd.Timestamp("2017-12-31T23:50:00-05:00")
    assert set(ts["source"]) == {"mpc"}
    # the look-ahead of the last horizons is January 2017's first day
    exo = build_exogenous(cfg)
    jan = build_exogenous(cfg.updated(simulation={"start": "2017-01-01T00:00:00-05:00"}))
    np.testing.assert_array_equal(exo.pv_wh[144:], jan.pv_wh[:144])


def test_every_variant_builds_through_the_one_factory():
    for name, v in VARIANTS.items():
        cfg = resolve(DAY, name).config
        assert all(getattr(cfg.controller, k) == val for k, val in v.overrides.items())
        assert make_controller(resolve(DAY, name)).name in ("baseline", "mpc")
    with pytest.raises(ValueError, match=r"choose one of baseline, .*mpc_paper"):
        make_controller(resolve(DAY, "mpc_typo"))


def test_a_variants_overrides_are_applied_once_per_run(monkeypatch, exo):
    """``resolve`` (through ``resolve_scenario``) is the one place: a run of ``hems
    reproduce`` (its stored-run key, the closed loop, the controller) applied the overrides
    three times before (issue 18, item 15)."""
    from resilient_hems.studies.reproduce import run_variant

    real, applied = ScenarioConfig.updated, []

    def counting(self, **sections):
        if "controller" in sections:
            applied.append(sections["controller"])
        return real(self, **sections)

    monkeypatch.setattr(ScenarioConfig, "updated", counting)
    run_variant(resolve_scenario(DAY, "mpc_paper"), exo, out=None)
    assert applied == [VARIANTS["mpc_paper"].overrides]
