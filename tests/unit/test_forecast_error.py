"""The forecast-error study (``studies.forecast_error``): its grid and task keys, the
measured PV forecast error, its rows, summary and resume, ``perfect`` as a plain run, and
``hems study forecast-error`` through a test app (the command is not registered in
``hems`` by this module)."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from resilient_hems.cli import app
from resilient_hems.config import ScenarioConfig, load_config
from resilient_hems.exogenous import build_exogenous
from resilient_hems.studies import forecast_error as fe
from resilient_hems.studies.engine import Engine
from resilient_hems.studies.reproduction_doc import forecast_error_table
from resilient_hems.studies.resilience import task_key, to_toml
from resilient_hems.studies.scenario import replay, resolve_scenario, run_scenario
from resilient_hems.studies.store import WALL_CLOCK_COLUMNS

PROMISED = ("forecaster", "error_pct", "seed", "window_start", "window", "controller",
            "fridge_violation_h_per_day", "fridge_not_served_h_per_day",
            "secondary_not_served_pct", "food_safe_usda", "food_safe_cdc", "status",
            "error_type", "error", "error_where", "pv_error_measured_pct")
"""The columns every row has (the brief's list, the status fields, the measured error)."""

TINY = fe.ForecastErrorSpec(forecasters=(fe.perfect(), fe.noisy(30.0, 0)),
                            controllers=("baseline",), irma_days=1.0, year_every_days=None)
"""The Irma week's first day with the perfect and the noisy (30 %) forecast: 2 tasks."""


def _rows(rows: pd.DataFrame) -> pd.DataFrame:
    rows = rows.drop(columns=[c for c in WALL_CLOCK_COLUMNS if c in rows])
    return rows.sort_values("key").reset_index(drop=True)


# -- the grid and its keys -------------------------------------------------------------------

@pytest.fixture(scope="module")
def weathers():
    """Both weathers of the full grid (the Irma file and the bundled year), read once."""
    w = fe.load_weathers(fe.ForecastErrorSpec())
    return w, {name: fe.weather_sha256(x) for name, x in w.items()}


def test_the_full_grid_has_every_forecaster_controller_and_window(weathers):
    w, digests = weathers
    spec = fe.ForecastErrorSpec()
    tasks = fe.make_tasks(spec, w, digests)
    # perfect, persistence, clearsky, noisy 0 (one seed), noisy 10/20/30/50 x seeds 0..4
    assert len(spec.forecasters) == 3 + 1 + 4 * 5
    starts = fe.window_starts(w["year"], fe.YEAR_EVERY_DAYS)
    assert [s.strftime("%m-%d") for s in starts] == [
        "01-01", "02-26", "04-23", "06-18", "08-13", "10-08", "12-03"]  # the year's worst last
    assert len(tasks) == 24 * 2 * (1 + 7)
    assert len({t.key for t in tasks}) == len(tasks)
    irma = [t for t in tasks if t.window == "irma"]
    assert {(t.start, t.end, t.days) for t in irma} == {
        ("2017-09-11T00:00:00-05:00", "2017-09-18T00:00:00-05:00", 7.0)}
    assert irma[0].config.weather.path == ""  # the bundled Irma file, not the year
    year = [t for t in tasks if t.window == "year"]
    assert {t.config.weather.path for t in year} == {fe.study_base(spec.base).weather.path}
    assert {t.days for t in year} == {7.0}
    by = {(t.forecaster.kind, t.forecaster.error_pct, t.forecaster.seed): t for t in irma
          if t.controller == "mpc"}
    persistence = next(t for t in irma if t.forecaster.kind == "persistence")
    assert math.isnan(persistence.forecaster.error_pct)  # no nominal error: NaN
    assert persistence.config.forecast.persistence == "yesterday_scaled"
    noisy = by[("noisy", 30.0, 3)]
    assert (noisy.config.forecast.kind, noisy.config.forecast.pv_error_pct,
            noisy.config.forecast.seed) == ("noisy", 30.0, 3)
    assert not any(k == ("noisy", 0.0, 1) for k in by)  # noisy at 0 %: one seed
    # MPC first on a cluster
    assert {t.priority for t in tasks if t.controller == "mpc"} == {1}
    assert {t.priority for t in tasks if t.controller == "baseline"} == {0}


def test_a_key_follows_the_forecaster_and_its_seed(weathers):
    w, digests = weathers
    spec = fe.ForecastErrorSpec(forecasters=(fe.perfect(), fe.noisy(30, 0), fe.noisy(30, 1),
                                             fe.noisy(10, 0)),
                                controllers=("baseline",), year_every_days=None)
    keys = [t.key for t in fe.make_tasks(spec, w, digests)]
    assert len(set(keys)) == 4  # every configuration and seed its own key
    assert [t.key for t in fe.make_tasks(spec, w, digests)] == keys  # the same again
    t = fe.make_tasks(spec, w, digests)[1]
    assert t.key == task_key(f"# window: irma\n{to_toml(t.config)}", "baseline",
                             digests["irma"])
    other = fe.make_tasks(spec, w, {**digests, "irma": "another weather"})
    assert not {x.key for x in other} & set(keys)


def test_quick_is_six_tasks_on_the_first_day(weathers):
    w, digests = weathers
    tasks = fe.make_tasks(fe.ForecastErrorSpec.quick(), w, digests)
    assert len(tasks) == 6
    assert {(t.window, t.start, t.days) for t in tasks} == {
        ("irma", "2017-09-11T00:00:00-05:00", 1.0)}
    assert {(t.forecaster.kind, t.forecaster.error_pct, t.forecaster.seed) for t in tasks} \
        == {("perfect", 0.0, 0), ("noisy", 0.0, 0), ("noisy", 30.0, 0)}
    assert {t.controller for t in tasks} == {"baseline", "mpc"}


def test_a_bad_grid_is_refused():
    with pytest.raises(ValueError, match="unknown controller"):
        fe.ForecastErrorSpec(controllers=("nope",))
    with pytest.raises(ValueError, match="unknown forecaster"):
        fe.Forecaster("crystal ball")
    with pytest.raises(ValueError, match="distinct"):
        fe.ForecastErrorSpec(forecasters=(fe.perfect(), fe.perfect()))
    # no nominal error is one value, whichever NaN says it
    with pytest.raises(ValueError, match="distinct"):
        fe.ForecastErrorSpec(forecasters=(fe.Forecaster("clearsky", float("nan")),
                                          fe.Forecaster("clearsky")))


# -- the measured error ----------------------------------------------------------------------

def test_the_measured_error_compares_each_forecast_with_its_target_step():
    """A forecast 30 % above the truth of the step ending 24 h on measures 30 % (an off-by-
    one step would not: the truth changes from step to step); night targets are left out,
    targets past the run's end come from the look-ahead."""
    cfg = ScenarioConfig().updated(simulation={"days": 1.0})
    exo = build_exogenous(cfg)
    n, ahead = exo.n_steps, 143
    ts = pd.DataFrame({"pv_potential_wh": exo.pv_wh[:n],
                       "forecast_pv_24h_wh": 1.3 * exo.pv_wh[np.arange(n) + ahead]})
    got = fe.measured_pv_error(ts, exo, 600)
    daylight = int((exo.pv_clearsky_model_wh[np.arange(n) + ahead] > 0).sum())
    assert got["pv_error_samples"] == daylight and 60 < daylight < 90
    assert got["pv_error_measured_pct"] == pytest.approx(30.0)
    assert got["pv_error_bias_pct"] == pytest.approx(30.0)
    shifted = ts.assign(forecast_pv_24h_wh=exo.pv_wh[np.arange(n) + ahead + 1])
    assert fe.measured_pv_error(shifted, exo, 600)["pv_error_measured_pct"] > 5.0
    dark = ts.assign(forecast_pv_24h_wh=np.nan)
    assert math.isnan(fe.measured_pv_error(dark, exo, 600)["pv_error_measured_pct"])


# -- running it ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    return out, fe.run_forecast_error(TINY, out, Engine(workers=0))


def test_rows_have_every_promised_column_and_the_files_are_written(tiny):
    out, result = tiny
    rows = result.rows
    assert (result.computed, result.skipped, len(rows)) == (2, 0, 2)
    assert set(PROMISED) <= set(rows.columns)
    assert list(rows["forecaster"]) == ["perfect", "noisy"]  # the grid's order
    assert list(rows["error_pct"]) == [0.0, 30.0] and list(rows["seed"]) == [0, 0]
    assert set(rows["status"]) == {"ok"} and set(rows["window"]) == {"irma"}
    assert rows["food_safe_usda"].map(type).eq(bool).all()
    saved = json.loads((out / fe.RESULTS).read_text())
    assert [r["key"] for r in saved["rows"]] == list(rows["key"])
    assert set(PROMISED) <= set(saved["rows"][0])
    assert saved["study"]["tasks"] == 2 and saved["study"]["tasks_ok"] == 2
    entries = {(e["forecaster"], e["controller"]): e for e in saved["summary"]}
    assert entries[("noisy", "baseline")]["runs"] == 1
    for name in saved["study"]["figures"]:
        assert (out / name).stat().st_size > 10_000
    assert len(saved["study"]["figures"]) == 6


def test_the_measured_error_of_a_noisy_run(tiny):
    """Perfect: 0 exactly. Noisy at 30 %: near 30 by a single day's measure. A day holds
    about 75 daylight pairs of an error correlated over 3 h and lognormal, a few
    independent samples: the measured error of one 1-day run scatters widely (seeds 0..19
    on this day: 16 to 52 %, mean 27 %; the module's doc). The band [10, 60] holds all of
    those; it fails on a forecast without error (0), one misaligned by a step (large) or
    one whose error is not the configured one by a factor of two."""
    _, result = tiny
    measured = result.rows.set_index("forecaster")["pv_error_measured_pct"]
    assert measured["perfect"] == 0.0
    assert 10.0 <= measured["noisy"] <= 60.0
    assert result.rows["pv_error_samples"].between(60, 90).all()


def test_a_row_and_the_folders_config_toml_rebuild_the_scenario_it_ran(tiny, weathers):
    """The run's provenance: the folder's config.toml (the study's base) and the row's
    ``scenario_layers`` give back the very scenario whose TOML the row's key hashes."""
    out, result = tiny
    _, digests = weathers
    base = load_config(out / "config.toml")
    for row in result.rows.itertuples():
        provenance = json.loads(row.scenario_layers)
        assert provenance["controller"] == row.controller
        assert [layer["source"] for layer in provenance["layers"]] == [
            "controller baseline", "window 2017-09-11T00:00:00-05:00",
            f"forecaster {'perfect' if row.forecaster == 'perfect' else 'noisy 30 %'}"]
        scenario = replay(base, provenance["layers"])
        assert row.key == task_key(f"# window: irma\n{to_toml(scenario)}", row.controller,
                                   digests["irma"])


def test_perfect_rows_are_a_plain_run_of_the_same_window(tiny):
    _, result = tiny
    row = result.rows.set_index("forecaster").loc["perfect"]
    direct = run_scenario(resolve_scenario(ScenarioConfig().updated(simulation={"days": 1.0}),
                                           "baseline")).metrics
    for name, value in direct.items():
        if name in WALL_CLOCK_COLUMNS:
            continue
        got = row[name]
        if value is None:
            assert got is None or pd.isna(got), name
        else:
            assert got == value, name


def test_a_second_run_computes_nothing_and_gives_the_same_rows(tiny):
    out, first = tiny
    again = fe.run_forecast_error(TINY, out, Engine(workers=0))
    assert (again.computed, again.skipped) == (0, 2)
    pd.testing.assert_frame_equal(_rows(again.rows), _rows(first.rows))
    assert again.summary["summary"] == first.summary["summary"]


def test_an_unknown_or_provisional_food_verdict_is_never_safe():
    base = {"window": "irma", "window_start": "s", "forecaster": "noisy", "error_pct": 30.0,
            "controller": "baseline", "status": "ok", "fridge_violation_h_per_day": 1.0,
            "fridge_not_served_h_per_day": 0.0, "secondary_not_served_pct": 5.0,
            fe.MEASURED: 25.0, "food_safe_cdc": True, "food_usda_open_at_end": False,
            "food_cdc_open_at_end": False}
    rows = pd.DataFrame([{**base, "key": "a", "seed": 0, "food_safe_usda": True},
                         {**base, "key": "b", "seed": 1, "food_safe_usda": None},
                         {**base, "key": "c", "seed": 2, "food_safe_usda": False},
                         # safe so far: still warm when the run ended
                         {**base, "key": "e", "seed": 4, "food_safe_usda": True,
                          "food_usda_open_at_end": True},
                         {"key": "d", "seed": 3, **{k: base[k] for k in (
                             "window", "window_start", "forecaster", "error_pct",
                             "controller")}, "status": "error"}])
    spec = fe.ForecastErrorSpec(forecasters=tuple(fe.noisy(30, s) for s in range(5)),
                                controllers=("baseline",), year_every_days=None)
    (entry,) = fe.summary_table(rows, spec)
    assert (entry["runs"], entry["ok"], entry["errors"], entry["seeds"]) == (5, 4, 1, 5)
    # safe for good: 1 of the 5 runs (unknown, failed and "safe so far" are not safe)
    assert entry["food_safe_usda_mean"] == pytest.approx(0.2)
    assert entry["food_safe_usda_unknown"] == 2  # the missing verdict and the failed run
    assert entry["food_safe_cdc_unknown"] == 1
    (curve,) = fe.curves(rows, spec)
    assert curve["metrics"]["food_safe_usda"] == {"mean": 0.2, "lo": 0.0, "hi": 1.0}
    assert curve["x"] == 30.0 and curve["seeds"] == 4


# -- the command -----------------------------------------------------------------------------

def test_the_quick_command_runs_prints_and_resumes(tmp_path):
    out = tmp_path / "fe"
    args = ["study", "forecast-error", "--out", str(out), "--quick", "--workers", "0"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    # 3 forecasters x the 3 default controllers (baseline, mpc, mpc_robust)
    assert "9 task(s) run, 0 found done; 9 ok, 0 failed" in text
    for needle in ("perfect", "noisy", "baseline", "mpc", "mean (min–max)"):
        assert needle in result.output
    # the noisy forecast at 0 % is the truth: the same runs as with the perfect one
    rows = json.loads((out / fe.RESULTS).read_text())["rows"]
    metrics = (*fe.METRICS, *fe.FOOD, fe.MEASURED)
    for controller in ("baseline", "mpc", "mpc_robust"):
        same = {(r["forecaster"], r["error_pct"]): [r[m] for m in metrics] for r in rows
                if r["controller"] == controller}
        assert same[("noisy", 0.0)] == same[("perfect", 0.0)]
    doc = forecast_error_table(json.loads((out / fe.RESULTS).read_text()))
    assert doc.startswith("9 runs: the Irma window (2017-09-11, 1 d);")
    assert doc.count("| irma | noisy | 30 |") == 3  # REPRODUCTION.md's block, each controller
    again = CliRunner().invoke(app, args)
    assert again.exit_code == 0, again.output
    assert "0 task(s) run, 9 found done" in " ".join(again.output.split())


def test_a_bad_scheduler_is_one_line(tmp_path):
    result = CliRunner().invoke(app, ["study", "forecast-error", "--out",
                                         str(tmp_path / "r"), "--quick", "--scheduler",
                                         "not a url"])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --scheduler ")
    assert not (tmp_path / "r").exists()
