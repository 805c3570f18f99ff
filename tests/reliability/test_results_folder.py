"""A results folder a new user may damage or reuse: destinations checked before the work,
damaged or foreign results never reused, what was recomputed or removed said, files
readable like any other."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from resilient_hems.cli import app

runner = CliRunner()


def _text(res) -> str:
    """The output with rich's line wrapping undone."""
    return " ".join(res.output.split())


@pytest.fixture()
def one_day(tmp_path: Path) -> Path:
    path = tmp_path / "day.toml"
    path.write_text("[simulation]\ndays = 1.0\n")
    return path


def _simulate(cfg: Path, out: Path, *extra: str):
    return runner.invoke(app, ["simulate", "--config", str(cfg), "--controller", "baseline",
                               "--out", str(out), *extra])


@pytest.mark.parametrize("where", ["file", "under_file"])
def test_an_output_path_that_cannot_be_a_folder_is_refused_before_the_work(tmp_path, one_day,
                                                                           where):
    blocker = tmp_path / "taken"
    blocker.write_text("x")
    out = blocker if where == "file" else blocker / "sub"
    res = _simulate(one_day, out)
    assert res.exit_code == 2 and "error:" in res.output and "Traceback" not in res.output
    assert "not a folder" in _text(res)


@pytest.mark.parametrize("where", ["out", "parent"])
def test_a_dangling_symbolic_link_in_the_output_path_is_named(tmp_path, one_day, where):
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "gone")
    out = link if where == "out" else link / "sub" / "run"
    res = _simulate(one_day, out)
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert (f"--out {out}: {link} is a symbolic link to {tmp_path / 'gone'}, which does not "
            "exist") in _text(res)
    assert "not a folder" not in _text(res)


def test_a_symbolic_link_loop_in_the_output_path_is_named(tmp_path, one_day):
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    res = _simulate(one_day, loop / "run")
    assert res.exit_code == 2
    assert f"{loop} is a symbolic link to {loop}, which leads back to itself" in _text(res)


def test_bench_json_under_a_dangling_symbolic_link_fails_before_the_benchmark(tmp_path):
    link = tmp_path / "link"
    link.symlink_to("gone")  # relative: read as written
    res = runner.invoke(app, ["bench", "--quick", "--cases", "baseline", "--json",
                              str(link / "bench.json")])
    assert res.exit_code == 2 and "every solve" not in res.output
    assert f"{link} is a symbolic link to gone, which does not exist" in _text(res)


def test_an_output_folder_through_a_working_symbolic_link_is_used(tmp_path, one_day):
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    res = _simulate(one_day, tmp_path / "link" / "run")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "real" / "run" / "summary.json").exists()


def test_the_results_table_is_printed_whole_to_a_pipe(tmp_path, one_day):
    """A log or a pipe gets every column header on one line (rich cut them to fit 120
    columns: "secondary not served %" became "secondary" over "not served %")."""
    from resilient_hems.report.tables import results_rows

    res = runner.invoke(app, ["reproduce", "--config", str(one_day), "--out",
                              str(tmp_path / "rep"), "--workers", "1"])
    assert res.exit_code == 0, res.output
    header = next(line for line in res.stdout.splitlines() if " run " in line)
    cols, _ = results_rows({}, None)
    assert "secondary not served %" in cols and "paper" not in cols
    for col in cols:
        assert col in header, (col, header)
    assert "…" not in res.stdout


def test_bench_json_to_an_unwritable_place_fails_before_the_benchmark(tmp_path):
    blocker = tmp_path / "taken"
    blocker.write_text("x")
    res = runner.invoke(app, ["bench", "--quick", "--cases", "baseline", "--json",
                              str(blocker / "bench.json")])
    assert res.exit_code == 2 and "is not a writable folder" in _text(res)
    assert "every solve" not in res.output  # nothing ran


def test_a_bench_that_dies_keeps_its_finished_cases_in_the_json(tmp_path, monkeypatch):
    """Results are written as they are produced: the second case fails, the first case's
    summary is in the file, marked incomplete."""
    from resilient_hems.studies.bench import run as bench_run

    real, calls = bench_run.run_case_isolated, []

    def dies_second(spec, progress=None):
        calls.append(spec.name)
        if len(calls) == 2:
            raise KeyboardInterrupt  # what a Ctrl-C in the middle of the week does
        return real(spec, progress)

    monkeypatch.setattr(bench_run, "run_case_isolated", dies_second)
    path = tmp_path / "bench.json"
    runner.invoke(app, ["bench", "--quick", "--cases", "mpc,baseline", "--json", str(path)])
    assert calls == ["mpc", "baseline"]
    data = json.loads(path.read_text())
    assert data["complete"] is False
    assert [c["name"] for c in data["cases"]] == ["mpc"]
    assert data["cases"][0]["n_solves"] == 144 and data["commit"]


def test_damaged_results_are_recomputed_and_said(tmp_path, one_day):
    out = tmp_path / "run"
    assert _simulate(one_day, out).exit_code == 0
    series = out / "timeseries_baseline.csv"
    whole = series.read_text()
    series.write_text(whole[: len(whole) // 2])  # truncated
    res = _simulate(one_day, out)
    assert res.exit_code == 0, res.output
    assert "timeseries_baseline.csv did not match its checksum" in _text(res)
    assert series.read_text() == whole
    (out / "metrics_baseline.json").write_text('{"metrics": ')  # corrupt
    res = _simulate(one_day, out)
    assert res.exit_code == 0 and "metrics_baseline.json was damaged" in _text(res)
    res = _simulate(one_day, out)
    assert "baseline: reused" in _text(res)
    prov = json.loads((out / "provenance.json").read_text())
    assert set(prov["files_sha256"]) >= {"timeseries_baseline.csv", "metrics_baseline.json",
                                         "summary.json", "inputs.csv", "config.toml"}


def test_another_scenario_into_the_same_folder_removes_the_earlier_results(tmp_path,
                                                                         one_day):
    out = tmp_path / "run"
    assert _simulate(one_day, out).exit_code == 0
    half = tmp_path / "half.toml"
    half.write_text("[simulation]\ndays = 0.5\n")
    res = runner.invoke(app, ["simulate", "--config", str(half), "--controller", "mpc",
                              "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "removed" in _text(res) and "timeseries_baseline.csv" in _text(res)
    assert not (out / "timeseries_baseline.csv").exists()
    assert len(pd.read_csv(out / "timeseries_mpc.csv")) == 72
    assert "days = 0.5" in (out / "config.toml").read_text()


def test_results_are_readable_like_any_new_file_and_name_their_units(tmp_path, one_day):
    out = tmp_path / "run"
    assert _simulate(one_day, out).exit_code == 0
    umask = os.umask(0)
    os.umask(umask)
    for name in ("timeseries_baseline.csv", "summary.json", "inputs.csv", "inputs.png"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o666 & ~umask, name
    cols = pd.read_csv(out / "inputs.csv", nrows=1).columns
    assert {"ghi_w_m2", "dni_w_m2", "temp_air_c", "wind_speed_m_s"} <= set(cols)


@pytest.mark.parametrize(("inject", "message"), [
    ("seed=3,seed=4", "seed is given twice"),
    ("solver_failure_rate=lots", "is not a number"),
    ("solver_failure_rate", "not of the form name=value"),
])
def test_inject_mistakes_are_named(tmp_path, one_day, inject, message):
    res = _simulate(one_day, tmp_path / "run", "--inject", inject)
    assert res.exit_code == 2 and message in _text(res)
