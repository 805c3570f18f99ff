"""The grid timeline (issue 20, outage awareness): ``[grid]`` and ``[loads] always_on_w``
validated; the plant with the grid up, by hand and under hypothesis; the observation's grid
status; the storm-watch forecast; the supervisor's normal mode, storm watch and always-on
reserve in closed loops, against hand-computed expectations."""

from __future__ import annotations

import tomllib

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pytest import approx
from typer.testing import CliRunner

from resilient_hems.cli import app
from resilient_hems.config import ScenarioConfig, Shortfall, parse_config, to_toml
from resilient_hems.control.baseline import BaselineController
from resilient_hems.control.mpc.dp import DPGrid, solve_dp
from resilient_hems.control.mpc.milp import MILPOptions, MILPSolver
from resilient_hems.control.mpc.problem import HorizonInputs, controller_model, simulate_model
from resilient_hems.control.supervisor import normal_mode
from resilient_hems.exogenous import GridTimeline, build_exogenous
from resilient_hems.forecast.grid import GridForecaster, with_grid
from resilient_hems.forecast.perfect import PerfectForecaster
from resilient_hems.messages import (
    Command,
    DecisionSource,
    Forecast,
    GridStatus,
    Observation,
    SolveStatus,
)
from resilient_hems.sim.plant import SimulatedPlant, plant_params, plant_step
from resilient_hems.sim.record import Col
from resilient_hems.studies.scenario import resolve_scenario, run_scenario

runner = CliRunner()
START = pd.Timestamp("2017-09-11T00:00:00-05:00")
# the paper's house at 10-min steps: compressor 250 W -> 41.667 Wh a step, inverter 0.9;
# battery charge limit 810 W -> 135 Wh a step into it, 121.5 Wh stored (eta_c 0.9)
E_FR_WH = 250.0 / 6.0
ETA_INV = 0.9
CHARGE_WH = 135.0
STORED_WH = 0.9 * CHARGE_WH


# ----------------------------------------------------------------------- configuration


def test_the_defaults_keep_the_grid_down_and_no_always_on_load():
    cfg = ScenarioConfig()
    assert cfg.grid.outage_start == "" and cfg.grid.outage_at is None
    assert cfg.grid.warning_h == 0.0 and cfg.loads.always_on_w == 0.0
    assert GridTimeline.of(cfg) == GridTimeline()
    assert not GridTimeline.of(cfg).up(pd.DatetimeIndex([START])).any()


def test_config_show_has_the_grid_and_the_always_on_load_and_reads_back(tmp_path):
    res = runner.invoke(app, ["config", "show"])
    assert res.exit_code == 0
    assert 'outage_start = ""' in res.stdout and "import_limit_w = 10000.0" in res.stdout
    assert "[W], range (0, 1e5]" in res.stdout and "[h], range [0, 720]" in res.stdout
    data = tomllib.loads(res.stdout)
    assert data["grid"] == {"outage_start": "", "import_limit_w": 1e4, "warning_h": 0.0}
    assert data["loads"]["always_on_w"] == 0.0 and len(data["loads"]["secondary"]) == 2
    cfg = ScenarioConfig().updated(grid={"outage_start": "2017-09-10T12:00:00-05:00",
                                         "warning_h": 6.0}, loads={"always_on_w": 15.0})
    assert parse_config(tomllib.loads(to_toml(cfg))) == cfg


def test_an_outage_start_may_be_a_toml_date_time():
    cfg = parse_config(tomllib.loads("[grid]\noutage_start = 2017-09-11T00:00:00-05:00\n"))
    assert cfg.grid.outage_at == START.to_pydatetime()


@pytest.mark.parametrize(("toml", "needle"), [
    ('[grid]\noutage_start = "tomorrow"\n', 'grid.outage_start = "tomorrow": not an ISO 8601'),
    ('[grid]\noutage_start = "2017-09-11T00:00:00"\n', "needs a UTC offset"),
    ("[grid]\nimport_limit_w = 0\n", "grid.import_limit_w = 0"),
    ("[grid]\nwarning_h = 12\n", "grid.warning_h = 12"),
    ("[grid]\nwarning_h = -1\n", "grid.warning_h = -1"),
    ("[grid]\ndown = true\n", "grid.down"),
    ("[loads]\nalways_on_w = -5\n", "loads.always_on_w = -5"),
])
def test_a_bad_grid_or_always_on_value_is_one_message_and_exit_2(tmp_path, toml, needle):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(toml)
    res = runner.invoke(app, ["simulate", "--config", str(cfg), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert needle in res.output
    assert "Traceback" not in res.output


def test_a_warning_without_an_outage_says_why():
    with pytest.raises(ValueError, match="needs an outage_start"):
        parse_config({"grid": {"warning_h": 3.0}})


# --------------------------------------------------------------------- the plant, by hand


def _params(always_on_w: float = 0.0, rule: Shortfall = Shortfall.BROWNOUT):
    return plant_params(ScenarioConfig().updated(loads={"always_on_w": always_on_w},
                                                 simulation={"shortfall": rule}))


def _balanced(r, pv_wh: float) -> None:
    assert r.pv_used_wh + r.grid_import_wh + r.discharge_wh == approx(
        r.house_load_wh + r.charge_wh, abs=1e-9)
    assert r.pv_used_wh + r.pv_spilled_wh == approx(pv_wh, abs=1e-12)


def test_grid_up_serves_the_loads_and_charges_at_the_limit_by_hand():
    # fridge + 45 Wh of secondary: (41.667 + 45) / 0.9 = 96.296 Wh at the bus; 100 Wh of PV
    # and 1666.7 Wh of grid: the charge takes its 135 Wh limit, the grid the rest:
    # 96.296 + 135 - 100 = 131.296 Wh
    p = _params()
    r = plant_step(3.0, 2700.0, Command(u_fr=1, u_s=1), 100.0, 28.0, 45.0, p,
                   grid_wh=10000.0 / 6.0)
    load = (E_FR_WH + 45.0) / ETA_INV
    assert r.house_load_wh == approx(load, rel=1e-12)
    assert (r.fridge_on, r.secondary_on, r.shortfall) == (1, 1, 0)
    assert r.charge_wh == approx(CHARGE_WH) and r.discharge_wh == 0.0
    assert r.grid_import_wh == approx(load + CHARGE_WH - 100.0, rel=1e-12)
    assert (r.pv_used_wh, r.pv_spilled_wh) == (approx(100.0), approx(0.0))
    assert r.e_bat_wh == approx(2700.0 + STORED_WH)
    _balanced(r, 100.0)


def test_pv_comes_first_and_the_grid_only_tops_it_up_by_hand():
    # 300 Wh of PV cover the 96.296 Wh of load and the 135 Wh charge: nothing imported,
    # 300 - 231.296 = 68.704 Wh spilt
    p = _params()
    r = plant_step(3.0, 2700.0, Command(u_fr=1, u_s=1), 300.0, 28.0, 45.0, p,
                   grid_wh=10000.0 / 6.0)
    assert r.grid_import_wh == 0.0
    assert r.pv_spilled_wh == approx(300.0 - (E_FR_WH + 45.0) / ETA_INV - CHARGE_WH)
    _balanced(r, 300.0)


def test_no_charge_commanded_imports_only_for_the_loads_by_hand():
    p = _params()
    r = plant_step(3.0, 2700.0, Command(u_fr=1, u_s=0, charge=0), 10.0, 28.0, 45.0, p,
                   grid_wh=1000.0)
    assert r.charge_wh == 0.0
    assert r.grid_import_wh == approx(E_FR_WH / ETA_INV - 10.0)
    _balanced(r, 10.0)


def test_a_grid_below_the_load_leaves_the_rest_to_the_battery_by_hand():
    # 10 Wh of PV + 20 Wh of grid against 96.296 Wh: the grid gives all it can, the battery
    # 66.296 Wh (E - 66.296 / 0.9)
    p = _params()
    r = plant_step(3.0, 2700.0, Command(u_fr=1, u_s=1), 10.0, 28.0, 45.0, p, grid_wh=20.0)
    deficit = (E_FR_WH + 45.0) / ETA_INV - 30.0
    assert r.grid_import_wh == 20.0 and r.charge_wh == 0.0
    assert r.discharge_wh == approx(deficit)
    assert r.e_bat_wh == approx(2700.0 - deficit / 0.9)
    _balanced(r, 10.0)


def test_the_always_on_load_is_served_and_shed_last_by_hand():
    # 30 W always-on: 5 Wh a step, 5.556 Wh at the bus
    ao = 5.0
    for rule in Shortfall:
        p = _params(30.0, rule)
        # a night on the battery: served with the loads, drawn from the battery
        r = plant_step(3.0, 3000.0, Command(u_fr=1, u_s=0), 0.0, 28.0, 45.0, p)
        assert r.always_on_wh == approx(ao)
        assert r.house_load_wh == approx((E_FR_WH + ao) / ETA_INV)
        assert r.discharge_wh == approx(r.house_load_wh)
        _balanced(r, 0.0)
        # the battery at its floor, 20 Wh of PV: fridge + always-on (51.85 Wh) is short;
        # a brown-out drops the whole bus, shedding keeps the always-on load (5.556 Wh)
        # and charges the battery with the rest
        r = plant_step(3.0, 1080.0, Command(u_fr=1, u_s=1), 20.0, 28.0, 45.0, p)
        assert (r.shortfall, r.fridge_on, r.secondary_on) == (1, 0, 0)
        assert r.fridge_power_available == 0  # the always-on load takes its share first
        if rule is Shortfall.BROWNOUT:
            assert (r.always_on_wh, r.house_load_wh) == (0.0, 0.0)
        else:
            assert r.always_on_wh == approx(ao)
            assert r.house_load_wh == approx(ao / ETA_INV)
            assert r.charge_wh == approx(20.0 - ao / ETA_INV)
        _balanced(r, 20.0)


def test_the_grid_down_adds_exactly_nothing():
    p = _params()
    for pv in (0.0, 30.0, 400.0):
        for e in (1080.0, 1100.0, 3000.0, 5400.0):
            cmd = Command(u_fr=1, u_s=1)
            assert plant_step(3.0, e, cmd, pv, 28.0, 51.33, p) == plant_step(
                3.0, e, cmd, pv, 28.0, 51.33, p, grid_wh=0.0)


commands = st.builds(Command, u_fr=st.integers(0, 1), u_s=st.integers(0, 1),
                     charge=st.integers(0, 1), rate=st.sampled_from([1.0, 2.0]),
                     discharge=st.integers(0, 1))


@settings(max_examples=400, deadline=None)
@given(cmd=commands, e_bat=st.floats(1080.0, 5400.0), t_fr=st.floats(-5.0, 30.0),
       pv=st.floats(0.0, 400.0), grid=st.one_of(st.just(0.0), st.floats(0.0, 2000.0)),
       secondary=st.sampled_from([0.0, 8.0, 51.33, 120.0]),
       always_on_w=st.sampled_from([0.0, 20.0, 150.0]), rule=st.sampled_from(list(Shortfall)))
def test_the_grid_up_step_conserves_energy(cmd, e_bat, t_fr, pv, grid, secondary,
                                           always_on_w, rule):
    p = _params(always_on_w, rule)
    r = plant_step(t_fr, e_bat, cmd, pv, 28.0, secondary, p, grid_wh=grid)
    # PV + grid import + discharge = loads / eta_inv + charge; PV = used + spilt
    _balanced(r, pv)
    assert 0.0 <= r.grid_import_wh <= grid + 1e-9
    assert r.pv_spilled_wh >= -1e-9 and r.charge_wh * r.discharge_wh == 0.0
    # the grid is drawn on only for what the PV does not cover, and spills nothing
    assert r.grid_import_wh == 0.0 or r.pv_spilled_wh == 0.0
    # the loads served, the always-on one included, over the inverter
    served = r.fridge_on * p.fridge.energy_on_wh + r.secondary_on * secondary + r.always_on_wh
    assert r.house_load_wh == approx(served / p.eta_inverter, abs=1e-9)
    assert r.always_on_wh in (0.0, approx(p.always_on_wh))
    assert r.e_bat_wh - e_bat == approx(
        p.battery.eta_charge * r.charge_wh - r.discharge_wh / p.battery.eta_discharge, abs=1e-9)
    # a grid that carries every load and the charge: nothing short, all served as commanded
    if grid >= r.house_load_wh + 2 * CHARGE_WH + 500.0:
        assert (r.shortfall, r.fridge_on, r.secondary_on) == (0, cmd.u_fr, cmd.u_s)
        assert r.discharge_wh == 0.0 and r.always_on_wh == approx(p.always_on_wh)


# ------------------------------------------------------------ observation and forecast


def _day(**grid) -> ScenarioConfig:
    return ScenarioConfig().updated(simulation={"days": 1.0}, grid=grid)


def test_the_observation_says_the_grid_is_up_until_the_outage():
    cfg = _day(outage_start="2017-09-11T06:00:00-05:00")
    exo = build_exogenous(cfg)
    plant = SimulatedPlant.of(cfg, exo)
    six = START + pd.Timedelta(hours=6)
    for now, want in ((START, GridStatus.UP), (six - pd.Timedelta(minutes=10), GridStatus.UP),
                      (six, GridStatus.DOWN), (six + pd.Timedelta(hours=3), GridStatus.DOWN)):
        assert plant.observe(now).grid is want
    default = build_exogenous(_day())
    assert SimulatedPlant.of(_day(), default).observe(START).grid is GridStatus.DOWN


def test_the_storm_watch_forecast_shows_the_outage_from_the_warning_on():
    cfg = _day(outage_start="2017-09-11T06:00:00-05:00", warning_h=2.0)
    exo = build_exogenous(cfg)
    inner = PerfectForecaster(exo, 144)
    fc = GridForecaster(inner, exo.grid, 144, 600)
    limit = 10000.0 / 6.0
    up = Observation(time=START, t_fr_c=2.0, e_bat_wh=3000.0, grid=GridStatus.UP)
    # 3 h before: not warned, the grid expected over the whole horizon
    early = fc.forecast(START + pd.Timedelta(hours=3), up)
    assert early.grid_wh is not None and np.all(early.grid_wh == limit)
    # 1 h before: warned, six steps of grid and then none
    late = fc.forecast(START + pd.Timedelta(hours=5), up)
    assert late.grid_wh is not None and len(late.grid_wh) == 144
    assert np.all(late.grid_wh[:6] == limit) and np.all(late.grid_wh[6:] == 0.0)
    np.testing.assert_array_equal(late.pv_wh, inner.forecast(START + pd.Timedelta(hours=5),
                                                             up).pv_wh)
    # the grid reported down: no grid planned for
    down = Observation(time=START, t_fr_c=2.0, e_bat_wh=3000.0, grid=GridStatus.DOWN)
    assert fc.forecast(START + pd.Timedelta(hours=5), down).grid_wh is None
    # a run without an outage time keeps its forecaster as it was
    plain = build_exogenous(_day())
    assert with_grid(inner, plain.grid, 144, 600) is inner


def test_normal_mode_is_the_grid_up_with_no_outage_in_view():
    n = 4
    fc = Forecast(np.zeros(n), np.full(n, 28.0), np.zeros(n))
    up = Observation(time=START, t_fr_c=2.0, e_bat_wh=3000.0, grid=GridStatus.UP)
    down = Observation(time=START, t_fr_c=2.0, e_bat_wh=3000.0)
    assert normal_mode(up, fc)
    assert normal_mode(up, Forecast(fc.pv_wh, fc.t_house_c, fc.secondary_wh,
                                    grid_wh=np.full(n, 100.0)))
    watch = Forecast(fc.pv_wh, fc.t_house_c, fc.secondary_wh,
                     grid_wh=np.array([100.0, 100.0, 0.0, 0.0]))
    assert not normal_mode(up, watch) and not normal_mode(down, fc)


# ----------------------------------------------------------------- closed loops


def _run(cfg: ScenarioConfig, kind: str = "mpc"):
    return run_scenario(resolve_scenario(cfg, kind))


@pytest.mark.parametrize("kind", ["baseline", "mpc"])
def test_normal_mode_fills_the_battery_from_half_in_the_hours_its_charge_limit_says(kind):
    # from 2700 Wh at 121.5 Wh stored a step: 22 steps reach 5373 Wh, the 23rd fills it
    # (3 h 50 min); the grid stays up all run, so every step is normal mode
    cfg = ScenarioConfig().updated(simulation={"days": 0.5},
                                   battery={"initial_energy_wh": 2700.0},
                                   grid={"outage_start": "2017-09-12T00:00:00-05:00"})
    ts = _run(cfg, kind).timeseries
    assert (ts[Col.SOURCE.value] == DecisionSource.NORMAL.value).all()
    e_next = ts[Col.E_BAT_NEXT_WH.value].to_numpy()
    steps = int(np.ceil((5400.0 - 2700.0) / STORED_WH))
    assert steps == 23
    np.testing.assert_allclose(e_next[:22], 2700.0 + STORED_WH * np.arange(1, 23), rtol=1e-12)
    assert np.all(e_next[steps - 1:] == approx(5400.0))
    # the loads passed through: the secondary served whenever wanted, nothing short
    wanted = ts[Col.SECONDARY_DEMAND_WH.value] > 0
    assert (ts.loc[wanted, Col.PLANT_SECONDARY_ON.value] == 1).all()
    assert ts[Col.PLANT_SHORTFALL.value].sum() == 0
    assert ts[Col.GRID_IMPORT_WH.value].sum() > 0
    # the fridge kept in its band by the thermostat that looks a step ahead: never below
    # 0 degC (the plain dead band overshot to -1.4), never a step above 4 degC, and it cycles
    t, on = ts[Col.T_FR_C.value].to_numpy(), ts[Col.CMD_U_FR.value].to_numpy()
    t_next = ts[Col.T_FR_NEXT_C.value].to_numpy()
    assert t_next.min() >= 0.0 and t_next.max() <= 4.0 + 1e-9
    assert np.all(on[t <= 0.0] == 0) and 0 < on.sum() < len(on)


def test_the_storm_watch_mpc_meets_the_outage_with_a_fuller_battery():
    # 2 h of warning from half a battery: the house not told charges at the normal limit,
    # 12 steps x 121.5 Wh = 1458 Wh, and meets the outage at 4158 Wh; told, the MPC plans
    # knowing the grid goes and may charge fast (2 x 135 Wh a step): full within 12 steps
    from resilient_hems.studies.warning import OUTAGE_AT, WarningCase, WarningSpec, outage_row

    spec = WarningSpec(ScenarioConfig(), ("mpc",), (2.0,), outage_days=0.25)
    rows = {}
    for told in (True, False):
        case = WarningCase("mpc", 2.0, told)
        scenario = spec.scenario(case)
        ts = run_scenario(scenario).timeseries
        rows[told] = outage_row(case, scenario, ts)
        before = ts[ts.index < OUTAGE_AT]
        want = DecisionSource.MPC if told else DecisionSource.NORMAL
        assert (before[Col.SOURCE.value] == want.value).all()
        assert (ts.loc[ts.index >= OUTAGE_AT, Col.GRID_IMPORT_WH.value] == 0).all()
    assert rows[False]["battery_at_outage_wh"] == approx(2700.0 + 12 * STORED_WH)
    assert rows[True]["battery_at_outage_wh"] == approx(5400.0)
    assert rows[True]["battery_at_outage_wh"] > rows[False]["battery_at_outage_wh"] + 1000


def test_an_always_on_load_is_served_every_step_and_reserved_by_the_mpc():
    # a day of the Irma week from half a battery with 40 W always on (6.67 Wh a step): the
    # MPC plans on PV minus 7.41 Wh a step (below zero every night step) and never lets the
    # plant shed it; the energy balance holds step by step
    cfg = ScenarioConfig().updated(simulation={"days": 1.0}, loads={"always_on_w": 40.0},
                                   battery={"initial_energy_wh": 2700.0})
    result = _run(cfg)
    ts, m = result.timeseries, result.metrics
    ao = ts[Col.ALWAYS_ON_SERVED_WH.value].to_numpy()
    assert ao == approx(np.full(len(ts), 40.0 / 6.0))
    assert m["always_on_not_served_steps"] == 0 and m["shortfall_steps"] == 0
    assert (ts[Col.SOURCE.value] == DecisionSource.MPC.value).all()
    load = ts[Col.PLANT_HOUSE_LOAD_WH.value]
    served = (ts[Col.FRIDGE_ENERGY_WH.value] + ts[Col.SECONDARY_SERVED_WH.value] + ao) / ETA_INV
    np.testing.assert_allclose(load, served, rtol=1e-12)
    np.testing.assert_allclose(
        ts[Col.PLANT_PV_USED_WH.value] + ts[Col.GRID_IMPORT_WH.value]
        + ts[Col.PLANT_DISCHARGE_WH.value], load + ts[Col.PLANT_CHARGE_WH.value], atol=1e-9)
    assert m["always_on_served_wh"] == approx(40.0 * 24.0)


def test_the_dp_and_the_milp_plan_on_a_net_energy_below_zero():
    # 12 night steps with 40 Wh of always-on draw at the bus and no PV: idle, the battery
    # falls by 40 / 0.9 Wh a step; both solvers see the draw (the MILP's PV column is
    # fixed to it) and agree with the model's replay
    model = controller_model(ScenarioConfig().updated(controller={"horizon_steps": 12}))
    inp = HorizonInputs(2.0, 2500.0, np.full(12, -40.0), np.full(12, 28.0), np.full(12, 51.33))
    dp = solve_dp(model, inp)
    dp_numpy = solve_dp(model, inp, DPGrid(kernel="numpy"))
    milp = MILPSolver(model, MILPOptions(time_limit_s=20.0)).solve(inp)
    assert dp_numpy.objective == approx(dp.objective, rel=1e-6)
    for plan in (dp, milp):
        assert plan.status is SolveStatus.OPTIMAL
        _, _, e, ok = simulate_model(model, inp, plan.u_fr, plan.u_s, plan.gamma > 1.0)
        assert ok.all()
        np.testing.assert_allclose(plan.e_bat_wh, e, atol=1e-6)
        idle = (plan.u_fr == 0) & (plan.u_s == 0)
        drop = -np.diff(np.concatenate(([2500.0], plan.e_bat_wh)))
        np.testing.assert_allclose(drop[idle], 40.0 / 0.9, rtol=1e-9)
    assert milp.objective == approx(dp.objective, rel=0.02)


def test_the_baseline_reserves_the_always_on_load():
    # 50 Wh deliverable (PV 10 Wh + battery 40 Wh): the compressor alone (46.3 Wh) fits,
    # with a 30-W always-on load (5.56 Wh more) it does not, and the baseline sheds it
    model = controller_model(ScenarioConfig())
    obs = Observation(time=START, t_fr_c=4.5, e_bat_wh=1080.0 + 40.0 / 0.9)
    fc = Forecast(np.full(1, 10.0), np.full(1, 28.0), np.zeros(1))
    assert BaselineController(model).decide(obs, fc).command.u_fr == 1
    assert BaselineController(model, always_on_wh=5.0).decide(obs, fc).command.u_fr == 0
    # under a storm watch the grid expected this step counts as supply
    watch = Forecast(fc.pv_wh, fc.t_house_c, fc.secondary_wh, grid_wh=np.full(1, 100.0))
    cmd = BaselineController(model, always_on_wh=5.0).decide(obs, watch).command
    assert (cmd.u_fr, cmd.charge) == (1, 1)
