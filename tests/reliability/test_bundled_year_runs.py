"""What ``hems simulate`` makes of the weather, as a user meets it (issue 18): the bundled
year runs on any day without options, its missing last 15 minutes held with a warning only
when a run needs them; a real gap in the period is still refused; weather on another step
is resampled with a one-line warning; a gzip bomb or a FIFO as weather ends in one error."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from resilient_hems.cli import app
from resilient_hems.weather import BUNDLED_YEAR, read_weather

runner = CliRunner()


def _simulate(tmp_path: Path, start: str | None = None, weather: str = BUNDLED_YEAR,
              *options: str) -> tuple[int, str, list[str]]:
    """``hems simulate`` of one day with the baseline: exit code, output and its warnings."""
    cfg = tmp_path / "day.toml"
    lines = [f'[weather]\npath = "{weather}"', "[simulation]\ndays = 1.0"]
    if start:
        lines.append(f"start = {start}")
    cfg.write_text("\n".join(lines) + "\n")
    res = runner.invoke(app, ["simulate", "--config", str(cfg), "--controller", "baseline",
                              "--out", str(tmp_path / "out"), *options])
    return res.exit_code, res.output, _warnings(res.stderr)


def _warnings(stderr: str) -> list[str]:
    """The "warning:" messages of ``stderr``, each joined into one line again (the console
    wraps them at its width), but pandas' deprecations (pytest shows those)."""
    messages: list[str] = []
    for line in stderr.splitlines():
        if not messages or re.match(r"(warning|error|note): |\w+: \d+/\d+ ", line):
            messages.append(line.strip())
        else:
            messages[-1] += " " + line.strip()
    return [m.removeprefix("warning: ") for m in messages
            if m.startswith("warning: ") and " is deprecated " not in m]


def _one_error(code: int, output: str) -> str:
    assert code == 2, output
    assert output.count("error:") == 1 and "Traceback" not in output
    return " ".join(output.split())


def test_a_june_day_on_the_bundled_year_runs_without_fill(tmp_path: Path) -> None:
    code, output, warned = _simulate(tmp_path, "2017-06-11T00:00:00-05:00")
    assert code == 0, output
    # the 15-min year at the default 10-min step is resampled, and says so; nothing else
    assert [w.split(":")[0] for w in warned] == [BUNDLED_YEAR]
    assert "the weather was resampled from 900 s (15 min) to 600 s (10 min)" in warned[0]


def test_december_31_on_the_bundled_year_runs_without_fill(tmp_path: Path) -> None:
    code, output, warned = _simulate(tmp_path, "2017-12-31T00:00:00-05:00")
    assert code == 0, output
    held = [w for w in warned if "use rows past the file's end" in w]
    assert held == [
        f"{BUNDLED_YEAR}: 2 step(s) of the period, from 2017-12-31T23:40:00-05:00, use rows past "
        "the file's end: the file ends at 2017-12-31T23:45:00-05:00, 1 row(s) short of the end "
        "of year 2017; those rows hold its last row (2017-12-31T23:30:00-05:00)"]
    assert any("repeat the data one year earlier" in w for w in warned)  # the last look-ahead
    assert (tmp_path / "out" / "summary.json").is_file()


def test_a_gap_inside_the_period_is_still_refused_without_fill(tmp_path: Path) -> None:
    year = read_weather(BUNDLED_YEAR).iloc[:-1]  # as shipped
    gappy = tmp_path / "gappy.csv"
    year.drop(year.index[15_000:15_004]).to_csv(gappy)  # 2017-06-06T06:00 .. 06:45
    code, output, _ = _simulate(tmp_path, "2017-06-06T00:00:00-05:00", str(gappy))
    msg = _one_error(code, output)
    assert "gappy.csv: gap in the time series" in msg
    assert "4 missing rows from 2017-06-06T06:00:00-05:00 to 2017-06-06T06:45:00-05:00" in msg
    assert "--fill" in msg


def test_a_30_min_file_is_resampled_with_one_warning_and_a_10_min_one_without(
    tmp_path: Path
) -> None:
    irma = read_weather()  # 10 min: NSRDB's 30-min values repeated
    half_hourly = tmp_path / "irma_30min.csv"
    irma.iloc[::3].to_csv(half_hourly)
    code, output, warned = _simulate(tmp_path, None, str(half_hourly))
    assert code == 0, output
    assert warned == [
        "irma_30min.csv: the weather was resampled from 1800 s (30 min) to 600 s (10 min) by "
        "the time-weighted mean of each step (each value repeated over 3 steps)"]
    code, output, warned = _simulate(tmp_path, None, "")
    assert code == 0 and warned == [], output


def test_a_gzip_bomb_as_weather_is_one_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, gzip_bomb
) -> None:
    from resilient_hems.weather import reading

    monkeypatch.setattr(reading, "MAX_WEATHER_BYTES", 2 << 20, raising=False)
    bomb = gzip_bomb(tmp_path / "bomb.csv.gz", 8)
    code, output, _ = _simulate(tmp_path, None, "", "--weather", str(bomb))
    assert "bomb.csv.gz: the file inflates to more than the limit of 2 MiB for a weather file" in (
        _one_error(code, output))


def test_a_fifo_as_weather_is_one_error_without_waiting(tmp_path: Path, run_hems) -> None:
    fifo = tmp_path / "weather.csv"
    os.mkfifo(fifo)
    res = run_hems("simulate", "--weather", str(fifo), "--controller", "baseline", "--out",
                   str(tmp_path / "out"), timeout=60)
    msg = _one_error(res.returncode, res.stderr)
    assert "weather.csv: cannot read" in msg and "it is a FIFO (named pipe), not a regular" in msg
