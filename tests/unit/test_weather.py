"""Unit tests of the weather reader/validator against the bundled files and broken fixtures."""

from __future__ import annotations

import gzip
import shutil
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from resilient_hems.weather import (
    BUNDLED_IRMA,
    BUNDLED_YEAR,
    REQUIRED_COLUMNS,
    WeatherError,
    WeatherPadding,
    bundled_path,
    infer_step_s,
    read_weather,
    resample_weather,
    select_period,
)

# resample_weather says that it resampled (WeatherResampled): tests that call it on purpose
# need not hear it; the tests of the warning catch it themselves
pytestmark = pytest.mark.filterwarnings("ignore:.*the weather was resampled:UserWarning")

DATA = Path(__file__).resolve().parents[1] / "data" / "weather"
TZ = "-05:00"
HEADER = "time,ghi,dni,temp_air,wind_speed\n"


def _write(tmp_path: Path, text: str, name: str = "w.csv") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _rows(*rows: str) -> str:
    return HEADER + "".join(f"{r}\n" for r in rows)


# --------------------------------------------------------------------------------------------
# bundled files
# --------------------------------------------------------------------------------------------


def test_bundled_paths_exist() -> None:
    assert bundled_path(BUNDLED_IRMA).is_file()
    assert bundled_path(BUNDLED_YEAR).is_file()


def test_irma_default_read() -> None:
    df = read_weather()
    assert len(df) == 1152
    assert infer_step_s(df) == 600
    assert list(df.columns) == list(REQUIRED_COLUMNS)
    assert all(df[c].dtype == np.float64 for c in df.columns)
    assert isinstance(df.index, pd.DatetimeIndex)
    assert df.index.name == "time"
    assert df.index.tz is not None
    assert df.index.is_monotonic_increasing and df.index.is_unique
    first = df.iloc[0]
    assert df.index[0] == pd.Timestamp("2017-09-11T00:00:00-05:00")
    assert df.index[0].utcoffset() == pd.Timedelta(hours=-5)
    assert (first["ghi"], first["temp_air"], first["wind_speed"]) == (0.0, 24.0, 6.8)
    assert df.index[-1] == pd.Timestamp("2017-09-18T23:50:00-05:00")
    assert df.attrs["source"] == BUNDLED_IRMA
    assert df.attrs["format"] == "csv"
    assert df.attrs["filled"] == ""


def test_irma_daily_ghi_matches_provenance() -> None:
    df = read_weather()
    daily_kwh_m2 = df["ghi"].groupby(df.index.date).sum() * 10 / 60 / 1000
    expected = [1.91, 6.40, 6.38, 4.81, 5.28, 3.40, 6.43, 5.98]
    assert len(daily_kwh_m2) == 8
    assert_allclose(daily_kwh_m2.to_numpy(), expected, atol=0.01)


def test_empty_string_and_bundled_name_resolve_to_bundled_files() -> None:
    assert len(read_weather("")) == 1152
    assert len(read_weather(BUNDLED_IRMA)) == 1152


def test_the_year_file_reads_without_fill_its_missing_last_row_held() -> None:
    # the source lacks 2017-12-31T23:45: not a gap, but a row past the file's end that holds
    # the last one (the values fill_gaps gives it too), named only when a period uses it
    df = read_weather(bundled_path(BUNDLED_YEAR))
    assert len(df) == 35040 and infer_step_s(df) == 900
    assert df.index[-1] == pd.Timestamp("2017-12-31T23:45:00-05:00")
    assert df.attrs["filled"] == ""
    assert df.attrs["held_from"] == "2017-12-31T23:45:00-05:00"
    assert_allclose(df.iloc[-1].to_numpy(), df.iloc[-2].to_numpy())
    filled = read_weather(bundled_path(BUNDLED_YEAR), fill_gaps=True)
    pd.testing.assert_frame_equal(df, filled)


def _year_without(tmp_path: Path, drop: slice) -> Path:
    """The bundled year (15 min) written as a plain CSV without the rows ``drop``."""
    shipped = read_weather(BUNDLED_YEAR).iloc[:-1]  # without the held 23:45
    path = tmp_path / "year.csv"
    shipped.drop(shipped.index[drop]).to_csv(path)
    return path


def test_a_year_file_short_of_more_than_an_hour_at_its_end_is_a_gap(tmp_path: Path) -> None:
    from resilient_hems.weather.validation import YEAR_END_HOLD_MAX_S

    assert YEAR_END_HOLD_MAX_S == 3600
    hour = read_weather(_year_without(tmp_path, slice(-3, None)))  # 23:45 and 3 before: 1 h
    assert hour.attrs["held_from"] == "2017-12-31T23:00:00-05:00" and len(hour) == 35040
    with pytest.raises(WeatherError) as exc:
        read_weather(_year_without(tmp_path, slice(-4, None)))
    msg = str(exc.value)
    assert "5 missing row(s) in 1 gap(s)" in msg and "at the end of year 2017" in msg
    assert "--fill" in msg


def test_rows_missing_at_the_start_of_a_year_file_are_still_a_gap(tmp_path: Path) -> None:
    with pytest.raises(WeatherError, match=r"1 missing row at 2017-01-01T00:00:00-05:00 at the "
                       r"start of year 2017"):
        read_weather(_year_without(tmp_path, slice(0, 1)))


def test_a_gap_inside_the_year_is_refused_without_fill(tmp_path: Path) -> None:
    path = _year_without(tmp_path, slice(15_000, 15_002))  # 2017-06-06T06:00 and 06:15
    with pytest.raises(WeatherError) as exc:
        read_weather(path)
    assert "2 missing rows from 2017-06-06T06:00:00-05:00 to 2017-06-06T06:15:00-05:00" in str(
        exc.value)
    assert len(read_weather(path, fill_gaps=True)) == 35040


def test_only_a_period_that_uses_the_held_rows_is_told() -> None:
    year = read_weather(BUNDLED_YEAR)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        june = select_period(year, pd.Timestamp(f"2017-06-11T00:00{TZ}"), 96, 900)
        dec = select_period(year, pd.Timestamp(f"2017-12-31T00:00{TZ}"), 95, 900)
    assert "padded" not in june.attrs and "padded" not in dec.attrs
    with pytest.warns(WeatherPadding) as caught:
        day = select_period(year, pd.Timestamp(f"2017-12-31T00:00{TZ}"), 96, 900)
    (msg,) = [str(w.message) for w in caught]
    assert msg == (
        f"{BUNDLED_YEAR}: 1 step(s) of the period, from 2017-12-31T23:45:00-05:00, use rows past "
        "the file's end: the file ends at 2017-12-31T23:45:00-05:00, 1 row(s) short of the end "
        "of year 2017; those rows hold its last row (2017-12-31T23:30:00-05:00)")
    assert "1 step(s) use rows past the file's end" in day.attrs["padded"]
    assert_allclose(day.iloc[-1].to_numpy(), day.iloc[-2].to_numpy())


def test_the_held_rows_are_told_at_the_simulation_step_too() -> None:
    ten = resample_weather(read_weather(BUNDLED_YEAR), 600)
    assert ten.index[-1] == pd.Timestamp(f"2017-12-31T23:50{TZ}")  # the year whole at 10 min
    with pytest.warns(WeatherPadding, match=r"2 step\(s\) of the period, from "
                      r"2017-12-31T23:40:00-05:00, use rows past the file's end"):
        select_period(ten, pd.Timestamp(f"2017-12-31T00:00{TZ}"), 144, 600)


def test_year_file_filled() -> None:
    df = read_weather(bundled_path(BUNDLED_YEAR), fill_gaps=True)
    assert len(df) == 35040
    assert infer_step_s(df) == 900
    assert df.index[-1] == pd.Timestamp("2017-12-31T23:45:00-05:00")
    assert "1 missing row(s)" in df.attrs["filled"]
    assert "interpolation" in df.attrs["filled"]
    assert set(REQUIRED_COLUMNS) <= set(df.columns)
    assert {"dhi", "clearsky_ghi", "solar_zenith", "pressure"} <= set(df.columns)
    assert not df.isna().any().any()
    # the added last row holds the previous (23:30) values
    assert_allclose(df.iloc[-1].to_numpy(), df.iloc[-2].to_numpy())


# --------------------------------------------------------------------------------------------
# broken fixtures: one test each, on the message text
# --------------------------------------------------------------------------------------------


def _error(name: str, **kw: bool) -> str:
    with pytest.raises(WeatherError) as exc:
        read_weather(DATA / name, **kw)
    msg = str(exc.value)
    assert msg.startswith(f"{name}:")
    return msg


def test_missing_column() -> None:
    msg = _error("missing_column.csv")
    assert "missing required column(s) ['wind_speed']" in msg
    assert "found columns ['time', 'ghi', 'dni', 'temp_air']" in msg


def test_nan_value() -> None:
    msg = _error("nan_value.csv")
    assert "3 NaN / empty value(s)" in msg
    assert "'ghi' 1 (first at line 4, 2017-09-12T12:20:00-05:00)" in msg
    assert "'dni' 2 (first at line 5, 2017-09-12T12:30:00-05:00)" in msg
    assert "fill_gaps=True" in msg


def test_nan_value_filled() -> None:
    df = read_weather(DATA / "nan_value.csv", fill_gaps=True)
    assert df.loc[f"2017-09-12T12:20:00{TZ}", "ghi"] == pytest.approx((820 + 798) / 2)
    assert df["dni"].iloc[-2:].tolist() == [630.0, 630.0]  # trailing NaN hold the last value
    assert "3 NaN value(s)" in df.attrs["filled"]


def test_non_numeric() -> None:
    msg = _error("non_numeric.csv")
    assert "column 'wind_speed', line 3 (2017-09-12T12:10:00-05:00): 'calm' is text" in msg
    assert "a plain number in m/s" in msg


def test_text_in_a_number_column_is_quoted_as_text_not_reported_missing() -> None:
    msg = _error("text_in_number.csv")
    # the first in file order; '#N/A' (a pandas NA spelling, not ours) is text too
    assert "column 'ghi', line 5 (2017-09-12T12:30:00-05:00): 'n/a W' is text, not a number" in msg
    assert "by column: 'ghi' 1; 'dni' 1" in msg
    assert "NaN / empty" not in msg
    assert "a plain number in W/m2" in msg and "leave its cell empty" in msg and "--fill" in msg


def test_text_is_refused_even_with_fill_gaps() -> None:
    msg = _error("text_in_number.csv", fill_gaps=True)
    assert "'n/a W' is text" in msg


def test_empty_cells_and_na_strings_stay_missing_values() -> None:
    msg = _error("na_strings.csv")
    assert "7 NaN / empty value(s)" in msg
    assert "'wind_speed' 2 (first at line 6, 2017-09-12T12:40:00-05:00)" in msg
    assert "is text" not in msg
    df = read_weather(DATA / "na_strings.csv", fill_gaps=True)
    assert df.attrs["filled"].startswith("filled 7 NaN value(s)")
    assert df.loc[f"2017-09-12T12:10:00{TZ}", "ghi"] == pytest.approx((812 + 805) / 2)


def test_text_in_an_extra_number_column_is_refused_not_dropped(tmp_path: Path) -> None:
    # dhi is used by the PV model when present: a typo must not silently drop the column
    text = "time,ghi,dni,dhi,temp_air,wind_speed\n" + "".join(
        f"2017-09-12T12:{m:02d}:00-05:00,800,600,{'x' if m == 10 else 100},30,1\n"
        for m in (0, 10, 20)
    )
    with pytest.raises(WeatherError, match=r"column 'dhi', line 3 \(.*\): 'x' is text"):
        read_weather(_write(tmp_path, text))


def test_infinite_value_is_named_as_such(tmp_path: Path) -> None:
    path = _write(tmp_path, _rows(f"2017-09-12T12:00:00{TZ},800,600,30,1",
                                  f"2017-09-12T12:10:00{TZ},800,600,inf,1"))
    with pytest.raises(WeatherError, match=r"column 'temp_air', line 3 .*'inf' is infinite"):
        read_weather(path)


def test_duplicate() -> None:
    msg = _error("duplicate_time.csv")
    assert "duplicate timestamp 2017-09-12T12:10:00-05:00 at lines 3 and 4" in msg
    assert "1 duplicated row(s)" in msg


def test_unsorted() -> None:
    msg = _error("unsorted_time.csv")
    assert "not sorted" in msg
    assert "backwards at line 4 (2017-09-12T12:10:00-05:00 after 2017-09-12T12:20:00-05:00" in msg
    assert "Sort the rows by time" in msg


def test_gap() -> None:
    msg = _error("gap.csv")
    assert "expected a uniform step of 600 s (10 min)" in msg
    assert "2 missing row(s) in 1 gap(s)" in msg
    assert "from 2017-09-12T12:30:00-05:00 to 2017-09-12T12:40:00-05:00" in msg
    assert "between line 4 (2017-09-12T12:20:00-05:00) and line 5" in msg
    assert "--fill" in msg


def test_gap_filled_by_time_interpolation() -> None:
    df = read_weather(DATA / "gap.csv", fill_gaps=True)
    assert len(df) == 7
    assert infer_step_s(df) == 600
    assert df["ghi"].tolist() == [800.0, 810.0, 820.0, 830.0, 840.0, 850.0, 860.0]
    assert df.attrs["filled"] == "filled 2 missing row(s) by linear time interpolation"


def test_unparseable_time_is_quoted_as_unparseable() -> None:
    msg = _error("unparseable_time.csv")
    assert "column 'time', line 3: '12/09/2017 12:10' cannot be parsed as a date and time" in msg
    assert "1 of 3 row(s) unparseable" in msg
    assert "without a UTC offset" not in msg
    assert "ISO 8601" in msg and "2017-09-11T00:00:00-05:00" in msg


def test_naive_timestamps() -> None:
    msg = _error("naive_time.csv")
    assert "without a UTC offset (naive) in 3 of 3 row(s)" in msg
    assert "first at line 2 ('2017-09-12T12:00:00')" in msg


def test_mixed_offsets() -> None:
    msg = _error("mixed_offsets.csv")
    assert "mixes UTC offsets: -05:00 (2 rows), -04:00 (2 rows)" in msg
    assert "line 4 ('2017-03-12T03:00:00-04:00')" in msg
    assert "daylight-saving" in msg


def test_kw_per_m2() -> None:
    msg = _error("kw_m2.csv")
    assert "column 'ghi'" in msg
    assert "looks like kW/m2; expected W/m2" in msg


def test_fahrenheit() -> None:
    msg = _error("fahrenheit.csv")
    assert "column 'temp_air' ranges from 86 to 88" in msg
    assert "looks like °F; expected °C" in msg


# --------------------------------------------------------------------------------------------
# other checks (written on the fly)
# --------------------------------------------------------------------------------------------


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(WeatherError, match=r"nope\.csv: weather file not found"):
        read_weather(tmp_path / "nope.csv")


def test_unreadable_gzip(tmp_path: Path) -> None:
    path = tmp_path / "bad.csv.gz"
    path.write_bytes(b"\x1f\x8b\x08\x00garbage")
    with pytest.raises(WeatherError, match=r"bad\.csv\.gz: .*cannot be decompressed"):
        read_weather(path)


def test_gzip_csv_and_case_insensitive_names(tmp_path: Path) -> None:
    text = "TIME, GHI ,DNI,Temp_Air,Wind_Speed,note\n" + "".join(
        f"2017-09-12T12:{m:02d}:00-05:00,{800 + m},{600 + m},30,1.0,x{m}\n" for m in (0, 15, 30)
    )
    path = tmp_path / "w.csv.gz"
    with gzip.open(path, "wt") as f:
        f.write(text)
    df = read_weather(path)
    assert list(df.columns) == list(REQUIRED_COLUMNS)  # non-numeric extra column dropped
    assert df.attrs["dropped_columns"] == ["note"]
    assert infer_step_s(df) == 900


def test_small_negative_irradiance_clipped_large_rejected(tmp_path: Path) -> None:
    ok = _write(
        tmp_path,
        _rows(f"2017-09-12T00:00:00{TZ},-3,-0.5,25,1", f"2017-09-12T12:00:00{TZ},800,600,30,2"),
    )
    df = read_weather(ok)
    assert df["ghi"].min() == 0.0 and df["dni"].min() == 0.0
    bad = _write(
        tmp_path,
        _rows(f"2017-09-12T00:00:00{TZ},-50,0,25,1", f"2017-09-12T12:00:00{TZ},800,600,30,2"),
    )
    with pytest.raises(WeatherError, match=r"'ghi' goes down to -50 W/m2"):
        read_weather(bad)


def test_irradiance_too_high(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        _rows(f"2017-09-12T11:00:00{TZ},90000,0,25,1", f"2017-09-12T12:00:00{TZ},800,600,30,2"),
    )
    with pytest.raises(WeatherError, match=r"'ghi' reaches 90000 W/m2 .*above 1500 W/m2"):
        read_weather(path)


@pytest.mark.parametrize(("wind", "text"), [(-1.0, "negative values"), (120.0, "above 75 m/s")])
def test_wind_speed_range(tmp_path: Path, wind: float, text: str) -> None:
    path = _write(
        tmp_path,
        _rows(
            f"2017-09-12T11:00:00{TZ},700,500,25,{wind}", f"2017-09-12T12:00:00{TZ},800,600,30,2"
        ),
    )
    with pytest.raises(WeatherError, match=text):
        read_weather(path)


def test_temperature_in_kelvin(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        _rows(f"2017-09-12T11:00:00{TZ},700,500,298,1", f"2017-09-12T12:00:00{TZ},800,600,303,2"),
    )
    with pytest.raises(WeatherError, match="looks like kelvin"):
        read_weather(path)


def test_irregular_step(tmp_path: Path) -> None:
    times = ["12:00", "12:10", "12:20", "12:27", "12:40"]
    path = _write(tmp_path, _rows(*(f"2017-09-12T{t}:00{TZ},800,600,30,1" for t in times)))
    with pytest.raises(WeatherError, match=r"irregular time step.*line 5"):
        read_weather(path, fill_gaps=True)


# --------------------------------------------------------------------------------------------
# NSRDB PSM3
# --------------------------------------------------------------------------------------------


def test_psm3_fixture() -> None:
    df = read_weather(DATA / "psm3_sample.csv")
    assert df.attrs["format"] == "psm3"
    assert len(df) == 4
    assert infer_step_s(df) == 1800
    assert df.index[0] == pd.Timestamp("2017-09-12T11:00:00-05:00")
    assert df.index[0].utcoffset() == pd.Timedelta(hours=-5)
    assert set(REQUIRED_COLUMNS) <= set(df.columns)
    assert {"dhi", "clearsky_ghi", "dew_point", "cloud_type", "solar_zenith", "albedo"} <= set(
        df.columns
    )
    assert not {"Year", "Month", "Day", "Hour", "Minute"} & set(df.columns)
    row = df.iloc[1]
    assert (row["ghi"], row["dni"], row["temp_air"], row["wind_speed"]) == (810, 660, 30, 1.6)
    assert df.attrs["metadata"]["latitude"] == pytest.approx(29.65)


def test_psm3_text_is_quoted_with_line_and_time() -> None:
    msg = _error("psm3_text.csv")
    assert (
        "NSRDB PSM3 column 'GHI', line 5 (2017-09-12T11:30:00-05:00): 'n/a W' is text, "
        "not a number" in msg
    )


def test_psm3_missing_marker_is_a_missing_value_on_its_own_line() -> None:
    # '-' is one of our missing markers (pvlib alone fails on it); a blank line precedes it
    msg = _error("psm3_missing.csv")
    assert "1 NaN / empty value(s) in column(s) 'ghi' 1 (first at line 6, " in msg
    df = read_weather(DATA / "psm3_missing.csv", fill_gaps=True)
    assert df["ghi"].iloc[1] == pytest.approx((780 + 825) / 2)


def test_psm3_integer_column_and_date_problems_are_named(tmp_path: Path) -> None:
    lines = (DATA / "psm3_sample.csv").read_text().splitlines()
    cols = lines[2].split(",")

    def with_cell(col: str, value: str) -> Path:
        row = lines[4].split(",")
        row[cols.index(col)] = value
        return _write(tmp_path, "\n".join([*lines[:4], ",".join(row), *lines[5:]]) + "\n")

    with pytest.raises(WeatherError, match=r"column 'Cloud Type', line 5 .*an empty cell is not"):
        read_weather(with_cell("Cloud Type", ""))
    with pytest.raises(WeatherError, match=r"line 5: Year/Month/Day/Hour/Minute 2017/13/12/11/30"):
        read_weather(with_cell("Month", "13"))


def test_psm3_old_layout_without_local_time_zone(tmp_path: Path) -> None:
    text = (
        "Source,Location ID,City,State,Country,Latitude,Longitude,Time Zone,Elevation\n"
        "NSRDB,1,-,-,-,29.65,-82.32,-5,54.5\n"
        "Year,Month,Day,Hour,Minute,GHI,DNI,Temperature,Wind Speed\n"
        "2017,1,1,12,0,500,600,20,2\n"
        "2017,1,1,13,0,520,610,21,2\n"
    )
    df = read_weather(_write(tmp_path, text))
    assert df.index[1] == pd.Timestamp("2017-01-01T13:00:00-05:00")
    assert infer_step_s(df) == 3600


def test_psm3_gzipped_and_missing_column(tmp_path: Path) -> None:
    lines = (DATA / "psm3_sample.csv").read_text().splitlines()
    cols = lines[2].split(",")
    drop = cols.index("Wind Speed")
    cut = [",".join(v for k, v in enumerate(line.split(",")) if k != drop) for line in lines[2:]]
    path = tmp_path / "psm3.csv.gz"
    with gzip.open(path, "wt") as f:
        f.write("\n".join(lines[:2] + cut) + "\n")
    with pytest.raises(WeatherError, match=r"psm3\.csv\.gz: NSRDB PSM3 .*\['wind_speed'\]"):
        read_weather(path)


# --------------------------------------------------------------------------------------------
# resampling
# --------------------------------------------------------------------------------------------


def _frame(step_min: int, ghi: list[float]) -> pd.DataFrame:
    idx = pd.date_range(f"2017-09-12T12:00{TZ}", periods=len(ghi), freq=f"{step_min}min")
    return pd.DataFrame({"ghi": ghi, "temp_air": [20.0 + k for k in range(len(ghi))]}, index=idx)


def test_resample_15_to_10_min_by_hand() -> None:
    # 15-min rows 12:00 a, 12:15 b, 12:30 c cover [12:00, 12:45). The 10-min step from 12:00
    # lies in a's interval, 12:10 is half a, half b, 12:20 lies in b's, 12:30 in c's; the
    # step from 12:40 would reach past 12:45 and is dropped.
    out = resample_weather(_frame(15, [100.0, 200.0, 300.0]), 600)
    expected_times = pd.date_range(f"2017-09-12T12:00{TZ}", periods=4, freq="10min")
    assert out.index.equals(expected_times)
    assert out["ghi"].tolist() == [100.0, 150.0, 200.0, 300.0]
    assert out["temp_air"].tolist() == [20.0, 20.5, 21.0, 22.0]
    assert infer_step_s(out) == 600
    assert "time-weighted mean" in out.attrs["resampled"]


@pytest.mark.parametrize(("step_min", "step_s", "how"), [
    (30, 600, "from 1800 s (30 min) to 600 s (10 min) by the time-weighted mean of each step "
              "(each value repeated over 3 steps)"),
    (10, 1800, "from 600 s (10 min) to 1800 s (30 min) by the time-weighted mean of each step "
               "(each step the mean of 3 rows)"),
    (15, 600, "from 900 s (15 min) to 600 s (10 min) by the time-weighted mean of each step "
              "(the rows held over 300 s (5 min), then averaged 2 at a time)"),
], ids=["30_to_10_min", "10_to_30_min", "15_to_10_min"])
def test_resampling_says_from_which_step_to_which_and_how(
    step_min: int, step_s: int, how: str
) -> None:
    from resilient_hems.weather import WeatherResampled

    src = _frame(step_min, [100.0 * k for k in range(12)])
    src.attrs["source"] = "w.csv"
    with pytest.warns(WeatherResampled) as caught:
        out = resample_weather(src, step_s)
    assert [str(w.message) for w in caught] == [f"w.csv: the weather was resampled {how}"]
    assert out.attrs["resampled"] == how


def test_weather_on_the_step_already_is_copied_without_a_word() -> None:
    df = read_weather()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = resample_weather(df, 600)
    pd.testing.assert_frame_equal(out, df)


def test_resampling_the_bundled_year_to_10_min_keeps_every_days_irradiation() -> None:
    year = read_weather(BUNDLED_YEAR, fill_gaps=True)
    ten = resample_weather(year, 600)
    assert len(ten) == 365 * 144 and ten.index[0] == year.index[0]
    wh_15 = (year["ghi"] * 0.25).groupby(year.index.date).sum()
    wh_10 = (ten["ghi"] / 6.0).groupby(ten.index.date).sum()
    # a day's energy moves only by what the one 10-min step straddling midnight (none: 15
    # and 10 min both divide the day) would carry: equal to rounding
    assert_allclose(wh_10.to_numpy(), wh_15.to_numpy(), rtol=1e-12, atol=1e-9)


def test_a_december_week_on_the_year_wraps_into_january_with_a_warning() -> None:
    year = read_weather(BUNDLED_YEAR, fill_gaps=True)
    start = pd.Timestamp(f"2017-12-28T00:00{TZ}")
    with pytest.warns(WeatherPadding, match=r"the last 384 step\(s\).*one year earlier"):
        week = select_period(year, start, 8 * 96, 900)
    assert week.index[0] == start and week.index[-1] == pd.Timestamp(f"2018-01-04T23:45{TZ}")
    jan = year.loc[f"2017-01-01T00:00{TZ}":f"2017-01-04T23:45{TZ}"]
    np.testing.assert_array_equal(week.iloc[-384:].to_numpy(), jan.to_numpy())
    assert "one year earlier" in week.attrs["padded"]


def test_the_irma_file_repeats_its_last_day_for_a_look_ahead_past_its_end() -> None:
    df = read_weather()
    with pytest.warns(WeatherPadding, match="the data's last day"):
        out = select_period(df, pd.Timestamp(f"2017-09-18T00:00{TZ}"), 2 * 144, 600)
    np.testing.assert_array_equal(out.iloc[144:].to_numpy(), out.iloc[:144].to_numpy())


def test_resample_30_to_10_min_hold_preserves_energy() -> None:
    src = _frame(30, [0.0, 300.0, 600.0])
    out = resample_weather(src, 600)
    assert out["ghi"].tolist() == [0.0] * 3 + [300.0] * 3 + [600.0] * 3
    assert out["ghi"].sum() * 600 == pytest.approx(src["ghi"].sum() * 1800)


def test_resample_coarser_is_mean() -> None:
    out = resample_weather(_frame(10, [0.0, 300.0, 600.0, 900.0, 100.0, 200.0, 5.0]), 1800)
    assert out["ghi"].tolist() == [300.0, 400.0]  # trailing incomplete interval dropped
    # 10 -> 15 min: time-weighted mean over [12:00, 12:15) = (10 * 0 + 5 * 300) / 15
    out15 = resample_weather(_frame(10, [0.0, 300.0, 600.0]), 900)
    assert out15["ghi"].tolist() == [100.0, 500.0]


def test_resample_irma_to_30_min_keeps_daily_energy() -> None:
    df = read_weather()
    out = resample_weather(df, 1800)
    assert len(out) == 384
    assert out["ghi"].sum() * 1800 == pytest.approx(df["ghi"].sum() * 600)


def test_resample_needs_uniform_data() -> None:
    df = _frame(10, [1.0, 2.0, 3.0]).drop(index=pd.Timestamp(f"2017-09-12T12:10{TZ}"))
    df = pd.concat([df, _frame(10, [4.0, 5.0, 6.0]).shift(3, freq="10min")])
    with pytest.raises(WeatherError, match="not uniform"):
        resample_weather(df, 300)


@settings(max_examples=30, deadline=None)
@given(
    values=st.lists(st.floats(0, 1200, allow_nan=False), min_size=2, max_size=30),
    factor=st.sampled_from([2, 3, 5, 6]),
)
def test_hold_then_mean_round_trips(values: list[float], factor: int) -> None:
    src = _frame(30, values)
    fine = resample_weather(src, 1800 // factor)
    back = resample_weather(fine, 1800)
    assert_allclose(back["ghi"].to_numpy(), src["ghi"].to_numpy(), rtol=1e-12, atol=1e-9)


# --------------------------------------------------------------------------------------------
# select_period
# --------------------------------------------------------------------------------------------


def test_select_period_exact_rows() -> None:
    df = read_weather()
    start = pd.Timestamp(f"2017-09-12T06:00:00{TZ}")
    out = select_period(df, start, 144, 600)
    assert len(out) == 144
    assert out.index[0] == start
    assert out.index[-1] == pd.Timestamp(f"2017-09-13T05:50:00{TZ}")
    # the paper's 7 simulated days plus the 8th as last horizon = the whole file
    assert len(select_period(df, pd.Timestamp(f"2017-09-11T00:00{TZ}"), 1152, 600)) == 1152


def test_select_period_naive_start_is_in_data_time_zone() -> None:
    df = read_weather()
    out = select_period(df, pd.Timestamp("2017-09-11 00:00"), 6, 600)
    assert out.index[0] == pd.Timestamp(f"2017-09-11T00:00{TZ}")


def test_select_period_too_short() -> None:
    df = read_weather()
    with pytest.raises(WeatherError) as exc:
        select_period(df, pd.Timestamp(f"2017-09-18T00:00{TZ}"), 300, 600)
    msg = str(exc.value)
    assert BUNDLED_IRMA in msg
    assert "from 2017-09-18T00:00:00-05:00 to 2017-09-20T02:00:00-05:00" in msg
    assert "data cover 2017-09-11T00:00:00-05:00 to 2017-09-19T00:00:00-05:00" in msg
    assert "156 step(s) missing (156 after the data end)" in msg


def test_select_period_before_start() -> None:
    df = read_weather()
    with pytest.raises(WeatherError, match=r"6 step\(s\) missing \(6 before the data start\)"):
        select_period(df, pd.Timestamp(f"2017-09-10T23:00{TZ}"), 10, 600)


def test_select_period_wrong_step() -> None:
    df = read_weather()
    with pytest.raises(WeatherError) as exc:
        select_period(df, pd.Timestamp(f"2017-09-11T00:00{TZ}"), 10, 900)
    msg = str(exc.value)
    assert "weather step is 600 s (10 min) but the simulation step is 900 s (15 min)" in msg
    assert "resample it to the simulation step" in msg


def test_select_period_off_grid() -> None:
    df = read_weather()
    with pytest.raises(WeatherError, match=r"not on the data's 600 s \(10 min\) grid"):
        select_period(df, pd.Timestamp(f"2017-09-11T00:05{TZ}"), 10, 600)


def test_select_period_from_year_file_after_resample(tmp_path: Path) -> None:
    copy = tmp_path / BUNDLED_YEAR
    with bundled_path(BUNDLED_YEAR).open("rb") as src, copy.open("wb") as dst:
        shutil.copyfileobj(src, dst)
    year = read_weather(copy, fill_gaps=True)
    ten = resample_weather(year, 600)
    out = select_period(ten, pd.Timestamp(f"2017-09-11T00:00{TZ}"), 1152, 600)
    assert len(out) == 1152
    assert infer_step_s(out) == 600
