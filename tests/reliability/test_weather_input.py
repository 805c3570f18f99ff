"""Hostile weather input ends in one WeatherError naming file, column, line or time, the value
and what to do, never in a traceback or a silent run: irradiance that contradicts the sun at
the site (shifted timestamps: the sun shining at midnight), text in number columns, times
that cannot be parsed, a gzip bomb, a FIFO or a directory instead of a file."""

from __future__ import annotations

import gzip
import os
import re
import string
import tracemalloc
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from resilient_hems.weather import (
    BUNDLED_IRMA,
    BUNDLED_YEAR,
    SUN_NIGHT_ELEVATION_DEG,
    SUN_NIGHT_IRRADIANCE_W_M2,
    WeatherError,
    check_sun,
    read_weather,
    resample_weather,
)

# resample_weather says that it resampled (WeatherResampled); these tests call it on purpose
pytestmark = pytest.mark.filterwarnings("ignore:.*the weather was resampled:UserWarning")

DATA = Path(__file__).resolve().parents[1] / "data" / "weather"
LAT, LON = 29.65, -82.32  # Gainesville, FL: the bundled files' site
SITE = {"latitude_deg": LAT, "longitude_deg": LON}


@pytest.fixture(scope="module")
def irma() -> pd.DataFrame:
    return read_weather(BUNDLED_IRMA, **SITE)


@pytest.fixture(scope="module")
def year() -> pd.DataFrame:
    return read_weather(BUNDLED_YEAR, fill_gaps=True, **SITE)


def _shifted(df: pd.DataFrame, hours: int) -> pd.DataFrame:
    out = df.copy()
    out.index = out.index + pd.Timedelta(hours=hours)
    return out


def _sun_error(df: pd.DataFrame, lat: float = LAT, lon: float = LON) -> str:
    with pytest.raises(WeatherError) as exc:
        check_sun(df, lat, lon)
    return str(exc.value)


# --------------------------------------------------------------------------------------------
# irradiance against the sun
# --------------------------------------------------------------------------------------------


def test_the_bundled_files_pass_the_solar_check_at_their_site(
    irma: pd.DataFrame, year: pd.DataFrame
) -> None:
    # NSRDB's half-hourly values held over 10-/15-min steps put irradiance next to sunrise
    # and sunset; the tolerance accepts them
    assert len(irma) == 1152 and len(year) == 35040
    check_sun(irma, LAT, LON)


def test_thresholds_are_the_documented_ones() -> None:
    assert (SUN_NIGHT_IRRADIANCE_W_M2, SUN_NIGHT_ELEVATION_DEG) == (50.0, -5.0)


SHIFTS = [
    (+1, "is daylight-saving time mixed up with standard time?", "-04:00"),
    (-1, "is daylight-saving time mixed up with standard time?", "-06:00"),
    (+5, "is the file in UTC written as local time?", "+00:00"),
    (-5, "is the UTC offset of the timestamps wrong", "-10:00"),
]


@pytest.mark.parametrize(("hours", "hint", "offset"), SHIFTS)
def test_the_irma_file_with_shifted_times_is_refused_naming_the_shift(
    tmp_path: Path, irma: pd.DataFrame, hours: int, hint: str, offset: str
) -> None:
    path = tmp_path / "irma_shifted.csv"
    _shifted(irma, hours).to_csv(path)
    assert len(read_weather(path)) == 1152  # no site: no solar check, as for existing callers
    with pytest.raises(WeatherError) as exc:
        read_weather(path, **SITE)
    msg = str(exc.value)
    assert msg.startswith("irma_shifted.csv: column 'ghi' is above 50 W/m2 at ")
    assert "step(s) when the sun is more than 5 degrees below the horizon at the site " in msg
    assert "(29.65 N, -82.32 E)" in msg
    first = re.search(r"first at line (\d+) \((\S+)\): (\d+) W/m2 with the sun ([\d.]+) deg", msg)
    assert first, msg
    line, when, value = int(first[1]), pd.Timestamp(first[2]), float(first[3])
    assert value > 50 and float(first[4]) > 5
    assert path.read_text().splitlines()[line - 1].startswith(str(when))  # the quoted line
    assert f"The timestamps look shifted by {hours:+d} h" in msg
    assert hint in msg
    assert f"write the UTC offset {offset} instead of -05:00" in msg
    assert f"moving every time by {-hours:+d} h" in msg


@pytest.mark.parametrize(("hours", "hint", "offset"), SHIFTS)
def test_the_year_file_with_shifted_times_is_refused_naming_the_shift(
    year: pd.DataFrame, hours: int, hint: str, offset: str
) -> None:
    msg = _sun_error(_shifted(year, hours))
    assert msg.startswith(f"{BUNDLED_YEAR}: column 'ghi' is above 50 W/m2 at ")
    assert f"The timestamps look shifted by {hours:+d} h" in msg
    assert hint in msg and f"write the UTC offset {offset} instead of -05:00" in msg


def test_local_time_labelled_as_utc_is_named(irma: pd.DataFrame) -> None:
    wall_clock_as_utc = irma.copy()
    wall_clock_as_utc.index = irma.index.tz_localize(None).tz_localize("UTC")
    msg = _sun_error(wall_clock_as_utc)
    assert "shifted by -5 h" in msg
    assert "is the file in local time (UTC-05:00) labelled as UTC?" in msg
    assert "write the UTC offset -05:00 instead of +00:00" in msg


def test_hourly_data_labelled_at_interval_ends_is_named(year: pd.DataFrame) -> None:
    hour_ending = _shifted(resample_weather(year, 3600), +1)
    msg = _sun_error(hour_ending)
    assert "shifted by +1 h" in msg
    assert "mark the ends of the hourly intervals rather than their starts?" in msg


def test_a_site_with_the_wrong_longitude_sign_is_named(irma: pd.DataFrame) -> None:
    msg = _sun_error(irma, lon=-LON)
    assert "shifted by +11 h" in msg
    assert "does the site's longitude have the wrong sign" in msg


def test_the_utc_as_local_fixture_is_refused() -> None:
    # two days of hourly means, the times 5 h late and labelled -05:00
    with pytest.raises(WeatherError) as exc:
        read_weather(DATA / "utc_as_local.csv", **SITE)
    msg = str(exc.value)
    assert msg.startswith("utc_as_local.csv: column 'ghi' is above 50 W/m2 at 8 step(s)")
    assert "first at line 16 (2017-09-12T19:00:00-05:00): 758 W/m2" in msg
    assert "shifted by +5 h" in msg and "is the file in UTC written as local time?" in msg


def test_daylight_at_night_without_a_shift_is_named_as_bad_values(
    tmp_path: Path, irma: pd.DataFrame
) -> None:
    spiked = irma.copy()
    spiked.loc["2017-09-14T02:00-05:00", "ghi"] = 300.0
    path = tmp_path / "spike.csv"
    spiked.to_csv(path)
    with pytest.raises(WeatherError) as exc:
        read_weather(path, **SITE)
    msg = str(exc.value)
    line = 2 + int(np.flatnonzero(irma.index == pd.Timestamp("2017-09-14T02:00-05:00"))[0])
    assert "at 1 step(s) when the sun" in msg
    assert f"first at line {line} (2017-09-14T02:00:00-05:00): 300 W/m2" in msg
    assert "bad values rather than shifted times" in msg and "shifted by" not in msg


def test_a_gap_filled_across_the_night_is_named(tmp_path: Path, irma: pd.DataFrame) -> None:
    # linear interpolation from one afternoon to the next morning puts daylight into the night
    night = (irma.index >= pd.Timestamp("2017-09-12T17:00-05:00")) & (
        irma.index < pd.Timestamp("2017-09-13T09:00-05:00")
    )
    path = tmp_path / "night_gap.csv"
    irma.loc[~night].to_csv(path)
    assert read_weather(path, fill_gaps=True).attrs["filled"]  # no site: filled silently
    with pytest.raises(WeatherError) as exc:
        read_weather(path, fill_gaps=True, **SITE)
    msg = str(exc.value)
    assert "(a row added by fill_gaps)" in msg
    assert "interpolates irradiance straight across the night" in msg


def test_daylight_in_a_row_held_past_the_end_of_a_year_file_is_named(irma: pd.DataFrame) -> None:
    from resilient_hems.weather.sun import check_sun_rows

    # as read_weather marks rows it holds past a year's end (validation._hold_year_end): the
    # rows from 2017-09-14T02:00 stand for ones the file lacks, one of them with daylight
    held_from = pd.Timestamp("2017-09-14T02:00-05:00")
    df = irma.copy()
    df.loc[held_from, "ghi"] = 300.0
    df.attrs["held_from"] = held_from.isoformat()
    lines = pd.Series(np.arange(len(df)) + 2, index=df.index)[df.index < held_from]
    with pytest.raises(WeatherError) as exc:
        check_sun_rows(df, LAT, LON, lines)
    msg = str(exc.value)
    assert ("first at 2017-09-14T02:00:00-05:00 (past the file's end, holding its last row): "
            "300 W/m2") in msg
    assert "holds the file's last row, which has daylight" in msg


def test_the_site_must_be_given_whole_and_valid(irma: pd.DataFrame) -> None:
    with pytest.raises(WeatherError, match="give both for the solar check, or neither"):
        read_weather(BUNDLED_IRMA, latitude_deg=LAT)
    for lat, lon, what in [
        (95.0, LON, r"latitude_deg must be a finite number in \[-90, 90\] degrees north"),
        (LAT, float("nan"), r"longitude_deg must be a finite number in \[-180, 180\]"),
        (True, LON, "got True"),
        (LAT, "82W", "got '82W'"),
    ]:
        with pytest.raises(WeatherError, match=what):
            check_sun(irma, lat, lon)  # type: ignore[arg-type]


def test_check_sun_needs_a_tz_aware_index_and_ghi(irma: pd.DataFrame) -> None:
    with pytest.raises(WeatherError, match="time-zone-aware, increasing DatetimeIndex"):
        check_sun(irma.tz_localize(None), LAT, LON)
    with pytest.raises(WeatherError, match="time-zone-aware, increasing DatetimeIndex"):
        check_sun(irma.iloc[::-1], LAT, LON)
    with pytest.raises(WeatherError, match="needs a 'ghi' column"):
        check_sun(irma.drop(columns="ghi"), LAT, LON)


# --------------------------------------------------------------------------------------------
# any text in any cell: a WeatherError that quotes it, never a traceback
# --------------------------------------------------------------------------------------------

ROWS = [
    ["2017-09-12T12:00:00-05:00", "812", "640", "30", "1.2"],
    ["2017-09-12T12:10:00-05:00", "820", "655", "30", "1.1"],
    ["2017-09-12T12:20:00-05:00", "805", "630", "31", "1.0"],
]
COLUMNS = ["time", "ghi", "dni", "temp_air", "wind_speed"]
NA = {"", "nan", "na", "n/a", "null", "none", "-"}
WORDS = st.text(string.ascii_letters + string.punctuation.replace(",", "").replace('"', "")
                + " ", min_size=1, max_size=12)


def _fuzz(n: int) -> settings:
    """Hypothesis settings of the fuzz tests: n examples; one file in tmp_path is rewritten by
    every example, so the function-scoped fixture is fine."""
    return settings(max_examples=n, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


def _with_cell(tmp_path: Path, row: int, col: int, cell: str) -> Path:
    """The small valid file with one cell replaced; row 0 is the header's."""
    rows = [COLUMNS[:], *(r[:] for r in ROWS)]
    rows[row][col] = cell
    path = tmp_path / "fuzz.csv"
    path.write_text("".join(",".join(r) + "\n" for r in rows))
    return path


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


@_fuzz(60)
@given(row=st.integers(1, 3), col=st.integers(1, 4), cell=WORDS)
def test_text_in_a_number_cell_is_quoted_as_text(
    tmp_path: Path, row: int, col: int, cell: str
) -> None:
    text = cell.strip()
    assume(text.lower() not in NA and not _is_number(text))
    with pytest.raises(WeatherError) as exc:
        read_weather(_with_cell(tmp_path, row, col, cell))
    msg = str(exc.value)
    assert msg.startswith(f"fuzz.csv: column '{COLUMNS[col]}', line {row + 1} (")
    assert f"'{text}' is text, not a number" in msg


@_fuzz(60)
@given(row=st.integers(1, 3), cell=WORDS)
def test_a_time_that_cannot_be_parsed_is_quoted(tmp_path: Path, row: int, cell: str) -> None:
    text = cell.strip()
    assume(text)
    with pytest.raises(WeatherError) as exc:
        read_weather(_with_cell(tmp_path, row, 0, cell))
    msg = str(exc.value)
    assert msg.startswith(f"fuzz.csv: column 'time', line {row + 1}: '{text}' cannot be parsed")


@_fuzz(100)
@given(row=st.integers(0, 3), col=st.integers(0, 4), cell=st.text(max_size=20))
def test_any_cell_ends_in_success_or_a_weather_error(
    tmp_path: Path, row: int, col: int, cell: str
) -> None:
    path = _with_cell(tmp_path, row, col, cell)
    try:
        read_weather(path, **SITE)
    except WeatherError as exc:
        assert str(exc).startswith("fuzz.csv: ")


PSM3 = (DATA / "psm3_sample.csv").read_text().splitlines()


@_fuzz(60)
@given(row=st.integers(0, 6), col=st.integers(0, 19), cell=st.text(max_size=12))
def test_any_psm3_cell_ends_in_success_or_a_weather_error(
    tmp_path: Path, row: int, col: int, cell: str
) -> None:
    lines = PSM3[:]
    fields = lines[row].split(",")
    fields[col] = cell
    lines[row] = ",".join(fields)
    path = tmp_path / "fuzz_psm3.csv"
    path.write_text("\n".join(lines) + "\n")
    try:
        read_weather(path, **SITE)
    except WeatherError as exc:
        assert str(exc).startswith("fuzz_psm3.csv: ")


# --------------------------------------------------------------------------------------------
# bounded reads: only a regular file, its size and its inflated text limited (issue 18)
# --------------------------------------------------------------------------------------------


def test_a_gzip_bomb_is_refused_at_the_limit_without_inflating_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, gzip_bomb
) -> None:
    from resilient_hems.weather import reading

    # the mechanism, at a limit of 2 MiB: 32 MiB of text (about 32 KB as gzip) are inflated
    # only up to it (the old reader inflated it whole, as 1 GiB became 9.6 GB of memory)
    monkeypatch.setattr(reading, "MAX_WEATHER_BYTES", 2 << 20, raising=False)
    bomb = gzip_bomb(tmp_path / "bomb.csv.gz", 32)
    assert bomb.stat().st_size < 256 << 10
    tracemalloc.start()
    try:
        with pytest.raises(WeatherError) as exc:
            read_weather(bomb)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 << 20, f"{peak / 2**20:.0f} MiB allocated to refuse it"
    assert str(exc.value) == (
        "bomb.csv.gz: the file inflates to more than the limit of 2 MiB for a weather file (a "
        "year at 1-min steps is about 50 MB of text, 7 MB as gzip); give a shorter period or "
        "a coarser step, or check that this is a weather file.")


def test_a_weather_file_larger_than_a_limit_is_refused_by_its_size(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, irma: pd.DataFrame
) -> None:
    from resilient_hems.userfiles import fmt_bytes
    from resilient_hems.weather import reading

    plain, packed = tmp_path / "irma.csv", tmp_path / "irma.csv.gz"
    irma.to_csv(plain)
    irma.to_csv(packed)  # pandas compresses by the suffix
    for path, constant, what in ((plain, "MAX_WEATHER_BYTES", "the file"),
                                 (packed, "MAX_WEATHER_GZIP_BYTES", "the gzip file")):
        size = path.stat().st_size
        monkeypatch.setattr(reading, constant, size // 2)
        with pytest.raises(WeatherError) as exc:
            read_weather(path)
        assert str(exc.value).startswith(
            f"{path.name}: {what} is {fmt_bytes(size)}, more than the limit of "
            f"{fmt_bytes(size // 2)} for a weather file (a year at 1-min steps")
        monkeypatch.undo()


def test_the_limits_are_far_above_a_year_at_1_min() -> None:
    from resilient_hems.weather.reading import (
        MAX_WEATHER_BYTES,
        MAX_WEATHER_GZIP_BYTES,
        bundled_path,
    )

    # the bundled year with all its 18 columns, at 15 times as many rows
    gz = bundled_path(BUNDLED_YEAR).read_bytes()
    year_1min_text, year_1min_gz = 15 * len(gzip.decompress(gz)), 15 * len(gz)
    assert (MAX_WEATHER_BYTES, MAX_WEATHER_GZIP_BYTES) == (256 << 20, 64 << 20)
    assert 5 * year_1min_text < MAX_WEATHER_BYTES and 9 * year_1min_gz < MAX_WEATHER_GZIP_BYTES


def test_a_fifo_or_a_directory_as_weather_is_refused_without_blocking(
    tmp_path: Path, no_hang
) -> None:
    fifo = tmp_path / "weather.csv"
    os.mkfifo(fifo)
    for path, kind in ((fifo, "a FIFO (named pipe)"), (tmp_path, "a directory")):
        with no_hang(10), pytest.raises(WeatherError) as exc:
            read_weather(path)
        assert str(exc.value) == (f"{path.name}: cannot read '{path}': it is {kind}, not a "
                                  "regular file; give the path of a weather CSV.")
