"""``hems study warning``: its runs as the study defines them, rows kept as each run ends,
a rerun that computes nothing already stored, and the command's table."""

from __future__ import annotations

import json

import pandas as pd
from pytest import approx
from typer.testing import CliRunner

from resilient_hems.cli import app
from resilient_hems.config import ScenarioConfig
from resilient_hems.studies.warning import (
    OUTAGE_AT,
    RESULTS,
    ROWS,
    TABLE,
    WarningCase,
    WarningSpec,
    run_warning,
)

runner = CliRunner()


def test_a_case_starts_at_its_warning_from_half_a_battery_and_ends_with_the_week():
    spec = WarningSpec(ScenarioConfig())
    assert [(c.controller, c.warning_h, c.told) for c in spec.cases()[:4]] == [
        ("baseline", 0.0, False), ("baseline", 3.0, True), ("baseline", 3.0, False),
        ("baseline", 12.0, True)]
    told = spec.scenario(WarningCase("mpc", 12.0, True)).config
    assert pd.Timestamp(told.simulation.start) == OUTAGE_AT - pd.Timedelta(hours=12)
    assert told.simulation.days == approx(7.5)
    assert told.battery.initial_energy_wh == 2700.0
    assert told.grid.outage_at == OUTAGE_AT.to_pydatetime() and told.grid.warning_h == 12.0
    assert told.weather.path == "gainesville_2017_15min.csv.gz"
    not_told = spec.scenario(WarningCase("mpc", 12.0, False)).config
    assert not_told.grid.warning_h == 0.0 and not_told.simulation == told.simulation


def test_rows_are_kept_as_runs_end_and_a_rerun_computes_only_what_is_missing(tmp_path):
    spec = WarningSpec(ScenarioConfig(), ("baseline",), (0.0, 2.0), outage_days=0.25)
    said: list[str] = []
    summary = run_warning(spec, tmp_path, said.append)
    assert len(said) == 3 and len(summary["rows"]) == 3
    lines = (tmp_path / ROWS).read_text().splitlines()
    assert len(lines) == 3
    zero, told, not_told = summary["rows"]
    assert zero["battery_at_outage_wh"] == 2700.0 and zero["grid_import_before_wh"] == 0.0
    # 2 h of normal charging at 121.5 Wh a step, told or not: a baseline gains nothing
    for row in (told, not_told):
        assert row["battery_at_outage_wh"] == approx(2700.0 + 12 * 121.5)
    assert told["storm_watch_steps"] == 12 and not_told["storm_watch_steps"] == 0
    assert json.loads((tmp_path / RESULTS).read_text())["rows"] == summary["rows"]
    assert (tmp_path / TABLE).read_text().count("\n") == 2 + 3
    # a run that died mid-row leaves a cut line; the rerun drops it and runs that case only
    (tmp_path / ROWS).write_text("\n".join(lines[:2]) + "\n" + lines[2][:40])
    again: list[str] = []
    rerun = run_warning(spec, tmp_path, again.append)
    assert again == ["baseline, 2 h, not told: done"]
    assert rerun["rows"] == summary["rows"]


def test_the_command_prints_the_table(tmp_path):
    res = runner.invoke(app, ["study", "warning", "--quick", "--controllers", "baseline",
                              "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "What a storm warning buys" in res.output and "battery at outage" in res.output
    assert len((tmp_path / ROWS).read_text().splitlines()) == 3
    bad = runner.invoke(app, ["study", "warning", "--quick", "--controllers", "oracle",
                              "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "oracle" in bad.output
