"""The plant contract a real house can keep (issue 20, first slice): apply acknowledges and
the outcome arrives in the next observation; observations are keyed by time and carry the
grid and the optional sensors; commands are leases the simulated house falls back from;
the loop survives a failing or slow part with the safe default; the Parquet sink keeps
memory bounded and never overwrites a part."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from resilient_hems.config import (
    ConfigError,
    FaultConfig,
    ScenarioConfig,
    SupervisorConfig,
    parse_config,
    to_toml,
)
from resilient_hems.control.factory import make_controller, resolve
from resilient_hems.estimate import make_estimator
from resilient_hems.exogenous import build_exogenous
from resilient_hems.forecast.faulty import RaisingForecaster
from resilient_hems.forecast.perfect import PerfectForecaster
from resilient_hems.messages import (
    Ack,
    Command,
    Decision,
    DecisionSource,
    Forecast,
    GridStatus,
    Observation,
    StateEstimate,
)
from resilient_hems.metrics import run_metrics
from resilient_hems.sim import loop as loop_module
from resilient_hems.sim.faults import FaultySensors
from resilient_hems.sim.loop import SimClock, run_loop
from resilient_hems.sim.plant import SimulatedAck, SimulatedPlant
from resilient_hems.sim.record import DTYPES, SIM_ONLY, Col, FrameSink, ParquetSink

DAY = ScenarioConfig().updated(simulation={"days": 1.0})
STEP = DAY.simulation.step_s  # 600 s
H = DAY.controller.horizon_steps
LO, HI = DAY.fridge.t_low_c, DAY.fridge.t_high_c  # 0 and 4 degC
PACKAGE = Path(__file__).resolve().parents[2] / "src" / "resilient_hems"


@pytest.fixture(scope="module")
def exo():
    return build_exogenous(DAY)


def _run(exo, plant=None, forecaster=None, controller=None, n=144, limits=None,
         estimator=None):
    sink = FrameSink()
    run_loop(plant or SimulatedPlant.of(DAY, exo), forecaster or PerfectForecaster(exo, H),
             estimator or make_estimator(DAY),
             controller or make_controller(resolve(DAY, "baseline")),
             SimClock(exo.times[:n], STEP), sink, limits=limits or DAY.supervisor)
    return sink.frame()


# --- apply acknowledges; the outcome arrives in the next observation ----------------------

def test_apply_acknowledges_and_the_outcome_is_the_next_observation(exo):
    plant = SimulatedPlant.of(DAY, exo)
    t0, t1 = exo.times[0], exo.times[1]
    first = plant.observe(t0)
    assert first.served is None and math.isnan(first.pv_w)
    assert first.grid is GridStatus.DOWN and first.t_house_c == exo.t_house_c[0]
    sent = Command(u_fr=1, u_s=1, expires_at=t0 + pd.Timedelta(minutes=20))
    ack = plant.apply(sent, t0)
    assert isinstance(ack, Ack) and ack.command == sent and ack.time == t0
    nxt = plant.observe(t1)
    # the full battery powers both loads at night: what was sent was served, and said so
    assert (nxt.served.fridge_on, nxt.served.secondary_on) == (1, 1)
    assert nxt.served.discharge_wh == ack.truth.result.discharge_wh > 0
    assert nxt.t_fr_c == ack.truth.result.t_fr_c and nxt.e_bat_wh == ack.truth.result.e_bat_wh
    assert nxt.t_house_c == exo.t_house_c[1]
    # PV power: the mean over the step before, Wh per 600-s step x 6 = W
    k = int(np.argmax(exo.pv_wh[:144] > 50))  # a step with sun
    assert SimulatedPlant.of(DAY, exo).observe(exo.times[k + 1]).pv_w == exo.pv_wh[k] * 6.0


class Spy:
    """Wraps a part; keeps every argument the loop gave it."""

    def __init__(self, inner, method):
        self.inner, self.method, self.args = inner, method, []

    def __getattr__(self, name):
        if name != self.method:
            return getattr(self.inner, name)

        def call(*args):
            self.args.extend(args)
            return getattr(self.inner, name)(*args)
        return call


def test_nothing_on_the_controller_side_gets_more_than_a_house_can_say(exo):
    forecaster = Spy(PerfectForecaster(exo, H), "forecast")
    estimator = Spy(make_estimator(DAY), "estimate")
    controller = Spy(make_controller(resolve(DAY, "baseline")), "decide")
    _run(exo, forecaster=forecaster, estimator=estimator, controller=controller, n=12)
    allowed = (pd.Timestamp, Observation, Forecast, StateEstimate)
    for spy in (forecaster, estimator, controller):
        assert spy.args and all(isinstance(a, allowed) for a in spy.args)


class HouseLike:
    """A plant that says only what a house can: its receipt carries no truth."""

    def __init__(self, plant):
        self.plant = plant

    def observe(self, now):
        return self.plant.observe(now)

    def apply(self, command, now):
        ack = self.plant.apply(command, now)
        return Ack(ack.command, ack.time)


def test_a_plant_without_a_simulator_leaves_the_simulation_only_columns_unknown(exo):
    ts = _run(exo, plant=HouseLike(SimulatedPlant.of(DAY, exo)), n=6)
    flags = [c.value for c in SIM_ONLY if DTYPES[c] == "int64"]
    floats = [c.value for c in SIM_ONLY if DTYPES[c] == "float64"]
    assert (ts[flags] == -1).all().all() and ts[floats].isna().all().all()
    # what the house side knows is there: its readings, the estimate, the commands
    assert ts[Col.MEASURED_T_FR_C.value].notna().all()
    assert (ts[Col.SOURCE.value] == "baseline").all() and (ts[Col.STEP_ERROR.value] == "").all()


# --- keyed by time ----------------------------------------------------------------------------

def test_an_observation_is_keyed_by_time_alone(exo):
    """No simulator's index travels with an observation (a real house has none): the
    forecaster goes by the time, the frozen-sensor fault ages a reading by the time."""
    assert "k" not in {f.name for f in dataclasses.fields(Observation)}
    perfect = PerfectForecaster(exo, H)
    for k in (0, 37, 143):
        now = exo.times[k]
        fc = perfect.forecast(now, Observation(now, 2.0, 4000.0))
        assert np.array_equal(fc.pv_wh, exo.pv_wh[k:k + H])
    faults = FaultConfig(sensor_stale_rate=0.2, stale_steps=3, seed=4)
    plant = FaultySensors(SimulatedPlant.of(DAY, exo), faults, STEP)
    ages = []
    for now in exo.times[:60]:
        ages.append(plant.observe(now).t_fr_age_s)
        plant.apply(Command(u_fr=0, u_s=0), now)
    # a spell of 3 steps: the frozen reading is 0, 600 and 1200 s old, then fresh again
    assert set(ages) <= {0.0, 600.0, 1200.0} and 1200.0 in ages


# --- commands are leases ----------------------------------------------------------------------

class LossyLink:
    """The simulated house behind a link that loses every command sent at ``lost`` (the
    controller's commands never arrive: the step passes on what the house holds)."""

    def __init__(self, plant: SimulatedPlant, lost):
        self.plant, self.lost, self.sent = plant, set(lost), []

    def observe(self, now):
        return self.plant.observe(now)

    def apply(self, command, now):
        self.sent.append(command)
        if now in self.lost:
            return SimulatedAck(command, now, truth=self.plant.run_step(now))
        return self.plant.apply(command, now)


class Greedy:
    """Commands the fridge and the lights on every step, whatever the fridge says."""

    name = "greedy"
    limits = SupervisorConfig()

    def decide(self, obs, forecast, estimate):
        return Decision(command=Command(u_fr=1, u_s=1), source=DecisionSource.BASELINE)


def test_every_command_carries_its_lease(exo):
    link = LossyLink(SimulatedPlant.of(DAY, exo), lost=())
    _run(exo, plant=link, controller=Greedy(), n=5)
    assert [c.expires_at for c in link.sent] == [t + pd.Timedelta(seconds=1200)
                                                 for t in exo.times[:5]]
    link3 = LossyLink(SimulatedPlant.of(DAY, exo), lost=())
    _run(exo, plant=link3, controller=Greedy(), n=2,
         limits=SupervisorConfig(command_lease_steps=3))
    assert link3.sent[1].expires_at == exo.times[1] + pd.Timedelta(seconds=1800)


def test_a_house_that_hears_nothing_follows_its_thermostat_and_sheds_the_lights(exo):
    lost = range(40, 80)  # steps whose commands never arrive
    link = LossyLink(SimulatedPlant.of(DAY, exo), lost={exo.times[k] for k in lost})
    ts = _run(exo, plant=link, controller=Greedy(), n=100)  # before the battery runs out
    own = ts[Col.PLANT_OWN_RULE.value].to_numpy()
    # the command of step 39 holds for two steps (39, 40), then the house is on its own
    # until a command arrives again at step 80
    assert own.tolist() == [0] * 41 + [1] * 39 + [0] * 20
    assert (ts[Col.CMD_U_S.value] == 1).all() and (ts[Col.PLANT_SHORTFALL.value] == 0).all()
    on = ts[Col.PLANT_FRIDGE_ON.value].to_numpy()
    lights = ts[Col.PLANT_SECONDARY_ON.value].to_numpy()
    assert (lights[41:80] == 0).all() and (on[:41] == 1).all() and (on[80:] == 1).all()
    assert (lights[:41] == 1).all()
    t = ts[Col.T_FR_C.value].to_numpy()
    assert t[41] < LO  # the greedy controller froze it
    for k in range(41, 80):  # the dead band, by hand: on at or above 4, off at or below 0
        want = 1 if t[k] >= HI else 0 if t[k] <= LO else on[k - 1]
        assert on[k] == want, k
    assert 0 < on[41:80].sum() < 39  # it cycled: on and off in the band
    # once back in the band it leaves it by at most one step's swing: 2.6 degC down with the
    # compressor on, 1.3 degC up with it off (the paper's fridge in a 28-degC house)
    back = 41 + int(np.argmax(t[41:80] >= LO))
    assert back < 75 and t[back:81].min() > LO - 2.6 and t[back:81].max() < HI + 1.3


def test_a_house_never_commanded_is_on_its_own_rule_from_the_start(exo):
    plant = SimulatedPlant.of(DAY, exo)
    step = plant.run_step(exo.times[0])  # fridge at 2 degC, compressor off: stays off
    assert step.own_rule == 1 and step.command == Command(u_fr=0, u_s=0)
    assert step.result.secondary_on == 0


# --- a failing or slow part: the safe default, recorded, and the loop goes on -----------------

def _safe_cooling_by_hand(t, was_on, th):
    """The supervisor's safe default compressor: the dead band one step ahead through the
    fridge model T' = a T + b u + d T_house (written out, sim/fridge constants)."""
    from resilient_hems.control.mpc.problem import controller_model
    fr = controller_model(DAY).fridge
    if t <= LO or fr.a * t + fr.b_on_c + fr.d * th < LO:
        return 0
    if fr.a * t + fr.d * th > HI:
        return 1
    return was_on


def test_a_forecaster_that_raises_gives_those_steps_the_safe_default(exo):
    chosen = [10, 11, 50]
    forecaster = RaisingForecaster(PerfectForecaster(exo, H),
                                   frozenset(exo.times[k] for k in chosen), "no sky today")
    ts = _run(exo, forecaster=forecaster, controller=make_controller(resolve(DAY, "mpc")))
    assert len(ts) == 144
    failed = ts[Col.STEP_ERROR.value] != ""
    assert np.flatnonzero(failed).tolist() == chosen
    rows = ts.iloc[chosen]
    assert (rows[Col.STEP_ERROR.value] == "forecast: RuntimeError: no sky today").all()
    assert (rows[Col.SOURCE.value] == "safe_default").all()
    assert (rows[Col.SOLVE_STATUS.value] == "step failed").all()
    assert (rows[Col.CMD_U_S.value] == 0).all()
    assert rows[Col.FORECAST_PV_1H_WH.value].isna().all()
    # the estimator kept going: the readings, as read
    assert (rows[Col.EST_T_FR_C.value] == rows[Col.MEASURED_T_FR_C.value]).all()
    cmd = ts[Col.CMD_U_FR.value].to_numpy()
    for k in chosen:  # the house temperature: the last forecast (the truth), shifted
        assert cmd[k] == _safe_cooling_by_hand(ts[Col.EST_T_FR_C.value].iloc[k], cmd[k - 1],
                                               exo.t_house_c[k]), k
    others = ts[~failed]
    assert (others[Col.SOURCE.value] == "mpc").all()
    m = run_metrics(ts, STEP, LO, HI)
    assert m["failed_steps"] == 3 and m["safe_default_steps"] == 3


def test_a_failed_step_keeps_the_robust_options_scoring_in_step(exo):
    """With the perfect forecast the robust MPC is the MPC bit for bit (it has no error to
    derate by); a failed step that the robust option did not record as unknown would shift
    its leads, score the truth against the wrong steps and derate."""
    at = frozenset(exo.times[k] for k in (30, 90))
    runs = [_run(exo, forecaster=RaisingForecaster(PerfectForecaster(exo, H), at),
                 controller=make_controller(resolve(DAY, kind)))
            for kind in ("mpc", "mpc_robust")]
    assert (runs[1][Col.STEP_ERROR.value] != "").sum() == 2
    for c in (Col.CMD_U_FR, Col.CMD_U_S, Col.CMD_CHARGE, Col.CMD_RATE, Col.E_BAT_NEXT_WH):
        np.testing.assert_array_equal(runs[0][c.value], runs[1][c.value])


def _raise_at(obj, method, times, part):
    inner = getattr(obj, method)

    def failing(*args):
        now = next(a for a in args if isinstance(a, pd.Timestamp | Observation))
        now = now.time if isinstance(now, Observation) else now
        if now in times:
            raise ValueError(f"{part} broke\nsecond line not recorded")
        return inner(*args)
    setattr(obj, method, failing)
    return obj


@pytest.mark.parametrize("part", ["observe", "estimate", "decide"])
def test_any_part_that_raises_gives_the_safe_default_and_the_loop_goes_on(exo, part):
    at = {exo.times[k] for k in (20, 21, 22)}
    plant, estimator = SimulatedPlant.of(DAY, exo), make_estimator(DAY)
    controller = make_controller(resolve(DAY, "baseline"))
    if part == "observe":
        _raise_at(plant, "observe", at, part)
    elif part == "estimate":
        _raise_at(estimator, "estimate", at, part)
    else:
        _raise_at(controller.inner, "decide", at, part)
    ts = _run(exo, plant=plant, estimator=estimator, controller=controller, n=40)
    errors = ts[Col.STEP_ERROR.value]
    assert (errors.iloc[20:23] == f"{part}: ValueError: {part} broke").all()
    assert (errors.drop(errors.index[20:23]) == "").all()
    assert (ts[Col.SOURCE.value].iloc[20:23] == "safe_default").all()
    assert (ts[Col.SOURCE.value].iloc[23:] == "baseline").all()  # back to the controller
    assert (ts[Col.CMD_U_S.value].iloc[20:23] == 0).all()
    t = ts[Col.EST_T_FR_C.value].to_numpy()
    assert np.isfinite(t).all()
    if part == "observe":
        assert ts[Col.MEASURED_T_FR_C.value].iloc[20:23].isna().all()
    if part in ("observe", "estimate"):
        # no estimate: the last one, one step on through the model under what was served
        fr = make_controller(resolve(DAY, "baseline")).model.fridge
        on = ts[Col.PLANT_FRIDGE_ON.value].to_numpy()
        for k in (20, 21, 22):
            want = fr.a * t[k - 1] + fr.b_on_c * on[k - 1] + fr.d * exo.t_house_c[k - 1]
            assert t[k] == pytest.approx(want, abs=1e-12), k


class SlowClock:
    """``time.perf_counter`` of the loop: a clock the forecaster moves on by hand."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self):
        return self.now


def test_a_step_past_its_deadline_gets_the_safe_default(exo, monkeypatch):
    clock = SlowClock()
    monkeypatch.setattr(loop_module, "time", clock)
    inner = PerfectForecaster(exo, H)
    # steps at which the MPC switches the compressor on from the middle of the band, where
    # the safe default keeps the latch: the latch must be the command sent, not the late one
    chosen = [19, 37]
    slow = {exo.times[k] for k in chosen}

    class Hanging:
        def forecast(self, now, obs):
            clock.now += 700.0 if now in slow else 0.001  # [s]; the default deadline: 600
            return inner.forecast(now, obs)

    ts = _run(exo, forecaster=Hanging(), controller=make_controller(resolve(DAY, "mpc")), n=40)
    errors = ts[Col.STEP_ERROR.value]
    assert np.flatnonzero(errors != "").tolist() == chosen
    assert errors.iloc[19] == ("deadline: forecast, estimate and decision took 700.000 s, "
                               "over the step's 600 s")
    source = ts[Col.SOURCE.value]
    assert (source.iloc[chosen] == "safe_default").all()
    assert (source.drop(source.index[chosen]) == "mpc").all()
    # the late decision was not sent: the safe default latches on what was sent before
    cmd = ts[Col.CMD_U_FR.value].to_numpy()
    for k in chosen:
        assert cmd[k - 1] == 0
        assert cmd[k] == _safe_cooling_by_hand(ts[Col.EST_T_FR_C.value].iloc[k], 0,
                                               exo.t_house_c[k]) == 0


# --- Parquet: bounded memory, parts that continue ---------------------------------------------

@pytest.fixture(scope="module")
def rows(exo):
    sink = FrameSink()
    run_loop(SimulatedPlant.of(DAY, exo), PerfectForecaster(exo, H), make_estimator(DAY),
             make_controller(resolve(DAY, "baseline")), SimClock(exo.times[:144], STEP), sink)
    return sink


def _feed(sink, rows, n, start=0):
    """``n`` rows, repeating the day's, at consecutive 10-min steps from step ``start``;
    the rows a Parquet sink held after each."""
    t0, held = rows.times[0], []
    for i in range(start, start + n):
        sink.append(t0 + pd.Timedelta(seconds=STEP * i), rows.rows[i % len(rows.rows)])
        if isinstance(sink, ParquetSink):
            held.append(sink.held)
    return held


def test_the_parquet_sink_holds_at_most_one_part_in_memory(rows, tmp_path):
    sink = ParquetSink(tmp_path / "steps", every=64)
    held = _feed(sink, rows, 1000)
    sink.close()
    assert max(held) < 64 and sink.held == 0
    assert len(sink.parts) == math.ceil(1000 / 64)
    back = sink.frame()
    assert len(back) == 1000 and back.index.is_monotonic_increasing
    whole = FrameSink()
    _feed(whole, rows, 1000)
    pd.testing.assert_frame_equal(back, whole.frame(), check_freq=False)


def test_a_restarted_sink_numbers_its_parts_after_the_first(rows, tmp_path):
    folder = tmp_path / "steps"
    first = ParquetSink(folder, every=50)
    _feed(first, rows, 130)
    first.close()
    part0 = (folder / "part-00000.parquet").read_bytes()
    second = ParquetSink(folder, every=50)  # a run restarted into the same folder
    _feed(second, rows, 70, start=130)
    second.close()
    names = sorted(p.name for p in folder.iterdir())
    assert names == [f"part-{i:05d}.parquet" for i in range(5)]
    assert [p.name for p in second.parts] == ["part-00003.parquet", "part-00004.parquet"]
    assert (folder / "part-00000.parquet").read_bytes() == part0
    back = pd.read_parquet(folder)
    whole = FrameSink()
    _feed(whole, rows, 200)
    pd.testing.assert_frame_equal(back, whole.frame(), check_freq=False)
    assert len(second.frame()) == 70


# --- configuration ------------------------------------------------------------------------------

def test_the_lease_and_the_deadline_are_supervisor_fields_with_units_and_ranges():
    shown = to_toml(ScenarioConfig()).split("[supervisor]")[1].split("\n[")[0]
    assert "\nstep_deadline_s = 600.0  # " in shown and "[s], range [0.001, 86400]" in shown
    assert "\ncommand_lease_steps = 2  # " in shown and "[steps], range [1, 1000]" in shown
    for field, bad, rule in (("command_lease_steps", 0, "greater than or equal to 1"),
                             ("step_deadline_s", 0.0, "greater than or equal to 0.001"),
                             ("command_lease_steps", 1001, "less than or equal to 1000")):
        with pytest.raises(ConfigError) as err:
            parse_config({"supervisor": {field: bad}})
        assert str(err.value).splitlines()[1:] == [f"  supervisor.{field} = {bad}: should be "
                                                   f"{rule}"]


def test_a_bad_lease_on_the_command_line_names_the_field_and_exits_2(tmp_path):
    from typer.testing import CliRunner

    from resilient_hems.cli import app
    path = tmp_path / "bad.toml"
    path.write_text("[supervisor]\ncommand_lease_steps = 0\n")
    res = CliRunner().invoke(app, ["config", "show", "--config", str(path)])
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert res.output.strip().splitlines() == [
        f"error: invalid configuration in {path}:",
        "  supervisor.command_lease_steps = 0: should be greater than or equal to 1"]
