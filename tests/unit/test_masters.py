"""Masters' stand-alone sizing, step by step against hand calculations, and the paper's
system A (3 panels in parallel, 2 batteries in series, 24 V) from its loads and the
bundled Gainesville year."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from resilient_hems.cli import app
from resilient_hems.config import ScenarioConfig
from resilient_hems.studies.masters import (
    PAPER_RESULT,
    DailyLoad,
    MastersInputs,
    array_current_a,
    charge_ah,
    daily_insolation_kwh_m2,
    dc_demand_wh,
    fridge_duty,
    inputs_from_config,
    masters_report,
    masters_sizing,
    nominal_storage_ah,
    paper_loads,
    peak_sun_hours,
    pv_charge_ah,
    scheduled_hours,
    series_count,
    whole_count,
)


def test_fridge_duty_balances_the_heat_leak():
    # leak (29 - 2) / 1.4749 = 18.3063 W; cooling 0.2324 x 250 = 58.1 W; 18.3063 / 58.1
    assert fridge_duty(29.0, 2.0, 1.4749, 0.2324, 250.0) == pytest.approx(0.315083, abs=1e-6)
    assert fridge_duty(1.0, 2.0, 1.4749, 0.2324, 250.0) == 0.0  # colder outside: never on
    assert fridge_duty(500.0, 2.0, 1.4749, 0.2324, 250.0) == 1.0  # cannot run over 100 %


@pytest.mark.parametrize(("start", "end", "hours"), [
    (18.0, 24.0, 6.0), (21.0, 9.0, 12.0), (0.0, 24.0, 24.0), (9.0, 21.0, 12.0)])
def test_scheduled_hours_wrap_midnight(start, end, hours):
    assert scheduled_hours(start, end) == hours


def test_demand_charge_and_storage_steps():
    assert dc_demand_wh(1800.0, 0.9) == pytest.approx(2000.0)
    assert charge_ah(2400.0, 24.0) == pytest.approx(100.0)
    assert nominal_storage_ah(100.0, 1.0, 0.8) == pytest.approx((100.0, 125.0))
    assert nominal_storage_ah(100.0, 3.0, 0.5) == pytest.approx((300.0, 600.0))
    assert pv_charge_ah(81.0, 0.81) == pytest.approx(100.0)
    assert peak_sun_hours(5.0) == 5.0
    assert array_current_a(100.0, 5.0) == pytest.approx(20.0)


@pytest.mark.parametrize(("x", "rounding", "n"), [
    (1.36, "up", 2), (1.36, "nearest", 1), (2.5, "nearest", 3), (2.49, "nearest", 2),
    (0.2, "up", 1), (0.2, "nearest", 1), (2.0 + 1e-12, "up", 2), (3.0, "nearest", 3)])
def test_whole_counts(x, rounding, n):
    assert whole_count(x, rounding) == n


def test_whole_count_refuses_nonsense():
    with pytest.raises(ValueError, match="finite"):
        whole_count(-1.0, "up")
    with pytest.raises(ValueError, match="finite"):
        whole_count(float("nan"), "up")


def test_series_counts():
    assert series_count(24.0, 12.0) == 2  # two 12 V batteries make 24 V
    assert series_count(24.0, 31.4) == 1  # one module's V_mp is above the bus
    assert series_count(48.0, 31.4) == 2


def _hand_inputs(*loads: DailyLoad, **kw) -> MastersInputs:
    return MastersInputs(loads=loads, insolation_kwh_m2_day=5.0, **kw)


def test_fridge_only_gives_the_paper_system_by_hand():
    r = masters_sizing(_hand_inputs(DailyLoad("fridge", 250.0, 7.2)))
    steps = {s.symbol: s.value for s in r.steps}
    # 1800 Wh/day AC / 0.9 = 2000 Wh DC; / 24 V = 83.333 Ah/day
    assert steps["E_ac"] == pytest.approx(1800.0)
    assert steps["E_dc"] == pytest.approx(2000.0)
    assert steps["Q_load"] == pytest.approx(83.3333, abs=1e-4)
    # x 1 day / 0.8 = 104.1667 Ah; / 225 Ah = 0.46296 -> 1 string of 24 / 12 = 2
    assert steps["Q_nom"] == pytest.approx(104.1667, abs=1e-4)
    assert steps["n_b,raw"] == pytest.approx(0.462963, abs=1e-6)
    # 83.333 / 0.81 = 102.881 Ah/day; / 5 h = 20.576 A; / 9.08 A = 2.2661 -> 3
    assert steps["Q_pv"] == pytest.approx(102.8807, abs=1e-4)
    assert steps["I_array"] == pytest.approx(20.5761, abs=1e-4)
    assert steps["n_p,raw"] == pytest.approx(2.26609, abs=1e-5)
    assert r.counts() == PAPER_RESULT
    assert (r.panels, r.batteries) == (3, 2)
    # controller ratings: 1 x 38.6 V open circuit, 3 x 9.64 A short circuit
    assert steps["V_oc,array"] == pytest.approx(38.6)
    assert steps["I_sc,array"] == pytest.approx(28.92)


def test_all_loads_need_more_than_the_paper_system_by_hand():
    loads = (DailyLoad("fridge", 250.0, 7.2), DailyLoad("lights", 48.0, 6.0),
             DailyLoad("fans", 260.0, 12.0))
    r = masters_sizing(_hand_inputs(*loads))
    # 5208 / 0.9 = 5786.67 Wh; / 24 = 241.11 Ah; / 0.8 = 301.39 Ah; / 225 = 1.3395 -> 2
    # 241.11 / 0.81 = 297.67 Ah; / 5 h = 59.53 A; / 9.08 = 6.556 -> 7
    assert (r.panels_parallel, r.batteries_parallel) == (7, 2)
    near = masters_sizing(_hand_inputs(*loads, rounding="nearest"))
    assert (near.panels_parallel, near.batteries_parallel) == (7, 1)
    derated = masters_sizing(_hand_inputs(*loads, derating=0.9))  # 6.556 / 0.9 = 7.28 -> 8
    assert derated.panels_parallel == 8
    assert r.cost_usd(_hand_inputs(*loads)) == 7 * 100 + 4 * 400


def test_paper_loads_from_the_configuration():
    cfg = ScenarioConfig()
    loads = paper_loads(cfg.fridge, cfg.loads.secondary, t_house_c=29.0)
    assert loads["lights"].energy_wh_per_day == pytest.approx(6 * 8 * 6)  # 288 Wh
    assert loads["fans"].energy_wh_per_day == pytest.approx(4 * 65 * 12)  # 3120 Wh
    # band middle 2 degC: 24 h x 0.315083 x 250 W = 1890.50 Wh
    assert loads["fridge"].energy_wh_per_day == pytest.approx(1890.50, abs=0.01)


def test_daily_insolation_sums_each_day():
    times = pd.date_range("2017-06-01", periods=2 * 96, freq="15min", tz="UTC-05:00")
    hour = times.hour + times.minute / 60
    ghi = np.where((hour >= 10) & (hour < 15), 1000.0, 0.0)  # 5 h of 1 kW/m2
    ghi[96:] *= 0.5
    daily = daily_insolation_kwh_m2(pd.DataFrame({"ghi": ghi}, index=times))
    assert daily.tolist() == pytest.approx([5.0, 2.5])


def test_an_unknown_load_is_refused():
    with pytest.raises(ValueError, match="unknown load 'pool'"):
        inputs_from_config(ScenarioConfig(), ["fridge", "pool"], t_house_c=29.0,
                           sun={"year_mean": 5.0, "worst_month_mean": 3.0})


@pytest.fixture(scope="module")
def real() -> dict:
    """The procedure on the paper's loads, house and the bundled Gainesville year."""
    return masters_report(ScenarioConfig())


def test_gainesville_gives_the_paper_system(real):
    assert {k: real[k] for k in PAPER_RESULT} == PAPER_RESULT
    assert real["matches_paper"] and real["cost_usd"] == 1100
    # NSRDB 2017 GHI: 4.99 kWh/m2/day over the year, December the worst month (3.07)
    sun = real["context"]["insolation"]
    assert sun["days"] == 365
    assert sun["year_mean"] == pytest.approx(4.995, abs=0.01)
    assert sun["worst_month"] == 12


def test_the_sensitivity_shows_what_decides(real):
    rows = {(r["loads"], r["insolation"], r["rounding"], r["derating"]): r
            for r in real["sensitivity"]}
    assert len(rows) == 24
    every = rows[("all", "year_mean", "up", 1.0)]
    assert (every["panels_parallel"], every["batteries_parallel"]) == (7, 2)
    assert not any(r["matches_paper"] for r in real["sensitivity"] if r["loads"] == "all")
    assert not any(r["matches_paper"] for r in real["sensitivity"]
                   if r["insolation"] == "worst_month")


def test_cli_json_prints_the_counts():
    res = CliRunner().invoke(app, ["masters", "--json"])
    assert res.exit_code == 0, res.output
    got = json.loads(res.stdout)
    assert {k: got[k] for k in PAPER_RESULT} == {"panels_series": 1, "panels_parallel": 3,
                                                  "batteries_series": 2,
                                                  "batteries_parallel": 1,
                                                  "dc_voltage_v": 24}


@pytest.mark.parametrize(("args", "needle"), [
    (["--loads", "fridge,pool"], "--loads: 'pool' is not known"),
    (["--rounding", "down"], "--rounding: 'down' is not known"),
])
def test_cli_bad_option_exit_2(args, needle):
    res = CliRunner().invoke(app, ["masters", *args])
    assert res.exit_code == 2
    assert needle in res.output
    assert "Traceback" not in res.output
