"""Weather input: read, validate, resample and slice irradiance/temperature/wind series.

Reads the project's headed CSV (``time`` column, ISO 8601 with UTC offset, optionally gzip) and
NSRDB PSM v3 CSV downloads (via pvlib), and refuses data that would silently corrupt a run.
"""

from __future__ import annotations

import csv
import datetime as dt
import gzip
import io
import math
import re
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = [
    "BUNDLED_IRMA",
    "BUNDLED_YEAR",
    "REQUIRED_COLUMNS",
    "WeatherError",
    "bundled_path",
    "infer_step_s",
    "read_weather",
    "resample_weather",
    "select_period",
]

REQUIRED_COLUMNS: tuple[str, ...] = ("ghi", "dni", "temp_air", "wind_speed")
"""Columns every weather table must have: GHI and DNI [W/m2], air temperature [degC],
wind speed [m/s]."""

BUNDLED_IRMA = "gainesville_irma_2017-09-11_8days_10min.csv.gz"
"""Bundled file: Gainesville FL, 2017-09-11 .. 09-18 (Hurricane Irma), 10-min, UTC-05:00."""

BUNDLED_YEAR = "gainesville_2017_15min.csv.gz"
"""Bundled file: Gainesville FL, all of 2017 at 15 min, UTC-05:00 (its last row is missing in
the source, so it needs ``fill_gaps=True``)."""

#: Irradiance above this [W/m2] is physically implausible at the surface.
IRRADIANCE_MAX_W_M2 = 1500.0
#: Irradiance at or above this [W/m2] (but below 0) is a sensor/model night offset: clipped to 0.
IRRADIANCE_CLIP_W_M2 = -10.0
#: Plausible air temperature range [degC].
TEMP_AIR_RANGE_C = (-60.0, 60.0)
#: Plausible wind speed upper bound [m/s].
WIND_SPEED_MAX_M_S = 75.0

_IRRADIANCE_COLUMNS = ("ghi", "dni", "dhi")
_NA_STRINGS = ("nan", "na", "n/a", "null", "none", "-")
_FILL_HINT = "pass fill_gaps=True (CLI: --fill) to interpolate gaps and NaN values in time"
_PSM3_DATE_COLUMNS = ("Year", "Month", "Day", "Hour", "Minute")
# pvlib's names for PSM columns -> the NSRDB-style names used by the bundled year file.
_PVLIB_TO_NSRDB = {
    "ghi_clear": "clearsky_ghi",
    "dhi_clear": "clearsky_dhi",
    "dni_clear": "clearsky_dni",
    "temp_dew": "dew_point",
}
_OFFSET_RE = re.compile(r"\d{2}:\d{2}(?::\d{2}(?:[.,]\d+)?)?\s*(Z|[+-]\d{2}(?::?\d{2})?)$")


class WeatherError(ValueError):
    """Weather data that cannot be used as they are.

    The message names the problem, where it is (file, column, first offending timestamp or
    line, how many rows) and what to do about it.
    """


# --------------------------------------------------------------------------------------------
# public helpers
# --------------------------------------------------------------------------------------------


def bundled_path(name: str) -> Traversable:
    """Location of a weather file shipped with the package.

    Parameters
    ----------
    name : str
        File name inside ``resilient_hems/data``, e.g. :data:`BUNDLED_IRMA`.

    Returns
    -------
    importlib.resources.abc.Traversable
        Path-like object (a :class:`pathlib.Path` for a normal installation); it supports
        ``read_bytes()``, ``is_file()`` and ``name``.
    """
    return files("resilient_hems") / "data" / name


def infer_step_s(df: pd.DataFrame) -> int:
    """Modal time step of a weather table.

    Parameters
    ----------
    df : pandas.DataFrame
        Table with a :class:`pandas.DatetimeIndex` of at least two rows.

    Returns
    -------
    int
        Most frequent difference between consecutive timestamps [s] (the smallest one if
        several are equally frequent).

    Raises
    ------
    WeatherError
        If the index is not a DatetimeIndex or has fewer than two rows.
    """
    diffs = _diffs_s(df.index, _source(df))
    values, counts = np.unique(diffs, return_counts=True)
    return int(values[counts == counts.max()].min())


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------


def read_weather(path: str | Path | None = None, *, fill_gaps: bool = False) -> pd.DataFrame:
    """Read and validate a weather file.

    Two layouts are recognised from the file's content (gzip-compressed or not):

    * the project's CSV: a header line with a ``time`` column (ISO 8601 timestamps with a UTC
      offset, e.g. ``2017-09-11T00:00:00-05:00``, marking the start of each interval) and
      numeric columns; column names are case-insensitive;
    * an NSRDB PSM v3 CSV download (two metadata lines, then a header starting
      ``Year,Month,Day,Hour,Minute``), read with :func:`pvlib.iotools.read_nsrdb_psm4`; times
      are in the file's fixed ``Time Zone`` offset. Columns are renamed to the NSRDB-style
      lower-case names of the bundled year file (``ghi``, ``dni``, ``dhi``, ``temp_air``,
      ``wind_speed``, ``clearsky_ghi``, ``dew_point``, ``cloud_type``, ...).

    Checks, each raising :class:`WeatherError`: the file exists and parses; the columns in
    :data:`REQUIRED_COLUMNS` are present; values are numeric and finite; timestamps carry one
    single UTC offset, are unique and increasing, and lie on a uniform step; no NaN values;
    plausible units (GHI/DNI/DHI in W/m2 and at most 1500 W/m2, ``temp_air`` in [-60, 60] degC,
    ``wind_speed`` in [0, 75] m/s). A GHI or DNI column whose maximum is above 0 but below
    2 W/m2 is taken to be in kW/m2 (so a file that holds only twilight hours is refused).
    A file whose first row is on 1 January and last row on 31 December of the same year must
    cover that whole year; missing rows at its start or end count as a gap. Irradiance values
    in [-10, 0) W/m2 (night offsets) are clipped to 0; more negative values are an error.
    Extra columns that are not numeric are dropped (their names go to
    ``df.attrs["dropped_columns"]``).

    Parameters
    ----------
    path : str or pathlib.Path or None, optional
        Weather file. ``None`` or ``""`` reads the bundled Irma week (:data:`BUNDLED_IRMA`);
        the bare name of a bundled file (e.g. :data:`BUNDLED_YEAR`) reads that file.
    fill_gaps : bool, optional
        Instead of failing on gaps and NaN values, reindex to the uniform step and fill them by
        linear interpolation in time (rows beyond the first/last row hold the nearest value).
        What was filled is described in ``df.attrs["filled"]``. Default False.

    Returns
    -------
    pandas.DataFrame
        Float columns, at least ``ghi`` [W/m2], ``dni`` [W/m2], ``temp_air`` [degC] and
        ``wind_speed`` [m/s], plus any other numeric columns of the file; a tz-aware, sorted,
        uniform :class:`pandas.DatetimeIndex` named ``time`` (interval start). ``attrs`` holds
        ``source`` (file name), ``format`` (``"csv"`` or ``"psm3"``), ``filled`` (``""`` if
        nothing was filled) and, for PSM3, ``metadata`` (pvlib's metadata dict).

    Raises
    ------
    WeatherError
        If the file is missing, unreadable or fails a check above.
    """
    source, name = _resolve(path)
    text = _read_text(source, name)
    lines = text.splitlines()
    if not any(line.strip() for line in lines):
        raise WeatherError(f"{name}: the file is empty; expected a header line and data rows.")
    if _looks_like_psm3(lines):
        df, line_no, meta = _parse_psm3(lines, name)
        fmt = "psm3"
    else:
        df, line_no = _parse_csv(text, name)
        meta = None
        fmt = "csv"
    df = _validate(df, line_no, name, fill_gaps)
    df.attrs["source"] = name
    df.attrs["format"] = fmt
    if meta is not None:
        df.attrs["metadata"] = meta
    return df


def _resolve(path: str | Path | None) -> tuple[Traversable | Path, str]:
    if path is None or str(path) == "":
        return bundled_path(BUNDLED_IRMA), BUNDLED_IRMA
    p = Path(path)
    if not p.exists():
        bundled = bundled_path(p.name)
        if str(path) == p.name and bundled.is_file():
            return bundled, p.name
        raise WeatherError(
            f"{p.name}: weather file not found at '{p}'. Check the path, or leave it empty to "
            f"use the bundled Irma week ({BUNDLED_IRMA})."
        )
    if not p.is_file():
        raise WeatherError(f"{p.name}: '{p}' is not a file; give the path of a weather CSV.")
    return p, p.name


def _read_text(source: Traversable | Path, name: str) -> str:
    try:
        raw = source.read_bytes()
    except OSError as exc:
        raise WeatherError(f"{name}: cannot read the file ({exc}); check its permissions.") from exc
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise WeatherError(
                f"{name}: the file looks gzip-compressed but cannot be decompressed ({exc}); "
                "it may be truncated, download or copy it again."
            ) from exc
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise WeatherError(
            f"{name}: not a UTF-8 text file (byte {exc.start} cannot be decoded); "
            "save it as UTF-8 CSV."
        ) from exc


def _csv_fields(line: str) -> list[str]:
    return [f.strip() for f in next(csv.reader([line]), [])]


def _looks_like_psm3(lines: list[str]) -> bool:
    if len(lines) < 3:
        return False
    header = _csv_fields(lines[2])
    return tuple(header[:4]) == _PSM3_DATE_COLUMNS[:4]


def _parse_csv(text: str, name: str) -> tuple[pd.DataFrame, np.ndarray]:
    try:
        raw = pd.read_csv(io.StringIO(text), dtype=str, skip_blank_lines=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as exc:
        raise WeatherError(
            f"{name}: cannot parse as CSV ({exc}); every row needs as many comma-separated "
            "fields as the header."
        ) from exc
    raw.columns = [str(c).strip().lower() for c in raw.columns]
    dup = sorted({c for c in raw.columns if list(raw.columns).count(c) > 1})
    if dup:
        raise WeatherError(
            f"{name}: duplicate column name(s) {dup} (names are case-insensitive); "
            "rename or remove the duplicates."
        )
    line_no = np.arange(len(raw)) + 2  # line 1 is the header
    keep = ~raw.isna().all(axis=1).to_numpy()
    raw, line_no = raw.loc[keep].reset_index(drop=True), line_no[keep]
    found = list(raw.columns)
    missing = [c for c in ("time", *REQUIRED_COLUMNS) if c not in found]
    if missing:
        raise WeatherError(
            f"{name}: missing required column(s) {missing}; found columns {found}. A weather "
            f"CSV needs 'time' (ISO 8601 with UTC offset) and {list(REQUIRED_COLUMNS)} "
            "(or give an NSRDB PSM3 download); add or rename the column(s)."
        )
    if raw.empty:
        raise WeatherError(f"{name}: the file has a header but no data rows.")
    index = _parse_times(raw["time"], line_no, name)
    values = _to_numeric(raw.drop(columns="time"), line_no, index, name)
    values.index = index
    return values, line_no


def _parse_times(col: pd.Series, line_no: np.ndarray, name: str) -> pd.DatetimeIndex:
    text = col.fillna("").astype(str).str.strip()
    empty = np.flatnonzero((text == "").to_numpy())
    if empty.size:
        raise WeatherError(
            f"{name}: column 'time' is empty at line {line_no[empty[0]]} ({empty.size} row(s)); "
            "every row needs a timestamp such as 2017-09-11T00:00:00-05:00."
        )
    found = text.str.extract(_OFFSET_RE, expand=False)
    naive = np.flatnonzero(found.isna().to_numpy())
    if naive.size:
        i = naive[0]
        raise WeatherError(
            f"{name}: column 'time' has timestamps without a UTC offset (naive) in {naive.size} "
            f"of {len(text)} row(s), first at line {line_no[i]} ('{text.iloc[i]}'). Write them "
            "with the offset of local standard time, e.g. 2017-09-11T00:00:00-05:00."
        )
    offsets = found.map({raw: _norm_offset(raw) for raw in found.unique()})
    counts_by_offset = offsets.value_counts(sort=False)
    distinct = list(dict.fromkeys(offsets))
    if len(distinct) > 1:
        counts = ", ".join(f"{o} ({counts_by_offset[o]} rows)" for o in distinct)
        i = int(np.flatnonzero((offsets != distinct[0]).to_numpy())[0])
        raise WeatherError(
            f"{name}: column 'time' mixes UTC offsets: {counts}; the first change is at line "
            f"{line_no[i]} ('{text.iloc[i]}'). This is usually daylight-saving time; write all "
            "timestamps in one fixed offset (local standard time), e.g. with pandas "
            "tz_convert('Etc/GMT+5')."
        )
    parsed = pd.to_datetime(text, format="ISO8601", errors="coerce", utc=True)
    bad = np.flatnonzero(parsed.isna().to_numpy())
    if bad.size:
        i = bad[0]
        raise WeatherError(
            f"{name}: column 'time' has {bad.size} unparseable timestamp(s), first at line "
            f"{line_no[i]} ('{text.iloc[i]}'); use ISO 8601, e.g. 2017-09-11T00:00:00-05:00."
        )
    index = pd.DatetimeIndex(parsed).tz_convert(_offset_tz(distinct[0]))
    index.name = "time"
    return index


def _norm_offset(raw: str) -> str:
    if raw == "Z":
        return "+00:00"
    digits = raw[1:].replace(":", "")
    return f"{raw[0]}{digits[:2]}:{digits[2:4] or '00'}"


def _offset_tz(offset: str) -> dt.tzinfo:
    sign = -1 if offset[0] == "-" else 1
    minutes = sign * (int(offset[1:3]) * 60 + int(offset[4:6]))
    return dt.timezone(dt.timedelta(minutes=minutes))


def _to_numeric(
    raw: pd.DataFrame, line_no: np.ndarray, index: pd.DatetimeIndex, name: str
) -> pd.DataFrame:
    """Convert string columns to float; required columns must be numeric, others are dropped."""
    out: dict[str, pd.Series] = {}
    dropped: list[str] = []
    for col in raw.columns:
        text = raw[col].astype(str).str.strip()
        blank = (text == "") | text.str.lower().isin(_NA_STRINGS)
        present = raw[col].notna().to_numpy() & ~blank.to_numpy()
        num = pd.to_numeric(text.where(present), errors="coerce").astype(float)
        bad = np.flatnonzero(present & ~np.isfinite(num.to_numpy()))
        if bad.size:
            if col not in REQUIRED_COLUMNS:
                dropped.append(col)
                continue
            i = bad[0]
            raise WeatherError(
                f"{name}: column '{col}' has {bad.size} non-numeric value(s), first "
                f"'{text.iloc[i]}' at line {line_no[i]} ({index[i].isoformat()}). Weather values "
                f"must be finite numbers; leave the cell empty for a missing value and "
                f"{_FILL_HINT}."
            )
        out[col] = num.reset_index(drop=True)
    df = pd.DataFrame(out)
    df.attrs["dropped_columns"] = dropped
    return df


def _parse_psm3(lines: list[str], name: str) -> tuple[pd.DataFrame, np.ndarray, dict]:
    from pvlib.iotools import read_nsrdb_psm4  # PSM3 and PSM4 share the SAM CSV layout

    meta = dict(zip(_csv_fields(lines[0]), _csv_fields(lines[1]), strict=False))
    if "Time Zone" not in meta:
        raise WeatherError(
            f"{name}: NSRDB PSM3 file without 'Time Zone' in its metadata (line 1); the times "
            "cannot be placed. Download the file again from the NSRDB."
        )
    try:
        tz_h = float(meta["Time Zone"])
    except ValueError:
        tz_h = math.nan
    if not tz_h.is_integer():
        raise WeatherError(
            f"{name}: NSRDB PSM3 metadata 'Time Zone' is '{meta['Time Zone']}' (line 2); only "
            "whole-hour UTC offsets are supported."
        )
    # pvlib's reader also needs these keys as numbers (older PSM3 files lack some of them).
    meta["Time Zone"] = str(int(tz_h))
    meta["Local Time Zone"] = _int_or(meta.get("Local Time Zone"), int(tz_h))
    meta["Elevation"] = _int_or(meta.get("Elevation"), 0)
    for key in ("Latitude", "Longitude"):
        meta[key] = meta.get(key) or "nan"
    head = io.StringIO()
    writer = csv.writer(head, lineterminator="\n")
    writer.writerow(meta.keys())
    writer.writerow(meta.values())
    body = "\n".join(line for line in lines[2:] if line.strip()) + "\n"
    try:
        data, metadata = read_nsrdb_psm4(io.StringIO(head.getvalue() + body), map_variables=True)
    except (ValueError, KeyError, TypeError, pd.errors.ParserError) as exc:
        raise WeatherError(_psm3_parse_problem(body, name, exc)) from exc
    line_no = np.arange(len(data)) + 4  # 2 metadata lines + header
    data = data.drop(columns=[c for c in _PSM3_DATE_COLUMNS if c in data.columns])
    data.columns = [
        _PVLIB_TO_NSRDB.get(c, c.strip().lower().replace(" ", "_")) for c in data.columns
    ]
    data = data.astype(float)
    data.index.name = "time"
    missing = [c for c in REQUIRED_COLUMNS if c not in data.columns]
    if missing:
        raise WeatherError(
            f"{name}: NSRDB PSM3 file lacks required column(s) {missing}; found columns "
            f"{list(data.columns)}. Download it again requesting the attributes ghi, dni, "
            "air_temperature and wind_speed."
        )
    if data.empty:
        raise WeatherError(f"{name}: NSRDB PSM3 file with a header but no data rows.")
    data.attrs["dropped_columns"] = []
    return data, line_no, metadata


def _int_or(value: str | None, default: int) -> str:
    try:
        return str(round(float(value))) if value not in (None, "") else str(default)
    except ValueError:
        return str(default)


def _psm3_parse_problem(body: str, name: str, exc: Exception) -> str:
    """Explain why pvlib could not read the data block of a PSM3 file."""
    try:
        raw = pd.read_csv(io.StringIO(body), dtype=str)
    except (pd.errors.ParserError, ValueError):
        raw = None
    if raw is not None:
        for col in raw.columns:
            text = raw[col].astype(str).str.strip()
            num = pd.to_numeric(text.where(raw[col].notna()), errors="coerce")
            bad = np.flatnonzero(raw[col].notna().to_numpy() & num.isna().to_numpy())
            if bad.size:
                return (
                    f"{name}: NSRDB PSM3 column '{col}' has {bad.size} non-numeric value(s), "
                    f"first '{text.iloc[bad[0]]}' at line {bad[0] + 4}; fix or re-download it."
                )
    return f"{name}: cannot read as an NSRDB PSM3 file ({type(exc).__name__}: {exc})."


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------


def _validate(df: pd.DataFrame, line_no: np.ndarray, name: str, fill_gaps: bool) -> pd.DataFrame:
    idx = df.index
    if len(idx) < 2:
        raise WeatherError(
            f"{name}: only {len(idx)} data row(s); at least 2 are needed to know the time step."
        )
    diffs = _diffs_s(idx, name)
    back = np.flatnonzero(diffs < 0)
    if back.size:
        i = back[0] + 1
        raise WeatherError(
            f"{name}: timestamps are not sorted: time goes backwards at line {line_no[i]} "
            f"({idx[i].isoformat()} after {idx[i - 1].isoformat()} at line {line_no[i - 1]}); "
            f"{back.size} place(s) in total. Sort the rows by time."
        )
    dup = np.flatnonzero(diffs == 0)
    if dup.size:
        i = dup[0] + 1
        raise WeatherError(
            f"{name}: duplicate timestamp {idx[i].isoformat()} at lines {line_no[i - 1]} and "
            f"{line_no[i]}; {dup.size} duplicated row(s) in total. Remove the duplicate rows."
        )
    step = infer_step_s(df)
    off = np.flatnonzero(diffs % step != 0)
    if off.size:
        i = off[0] + 1
        raise WeatherError(
            f"{name}: irregular time step: the modal step is {_fmt_step(step)} but line "
            f"{line_no[i]} ({idx[i].isoformat()}) is {_fmt_step(int(diffs[i - 1]))} after the "
            f"previous row; {off.size} such place(s). Put the data on a uniform grid first."
        )
    td = pd.Timedelta(seconds=step)
    gaps = np.flatnonzero(diffs > step)
    n_inside = int((diffs[gaps] // step - 1).sum())
    n_before, n_after = _year_edge_missing(idx, td)
    n_missing = n_inside + n_before + n_after
    if n_missing and not fill_gaps:
        n_gaps = gaps.size + (n_before > 0) + (n_after > 0)
        if n_before:
            first = (
                f"{_missing(idx[0] - n_before * td, n_before, td)} at the start of year "
                f"{idx[0].year} (the file starts at line {line_no[0]} with {idx[0].isoformat()})"
            )
        elif gaps.size:
            i = gaps[0]
            first = (
                f"{_missing(idx[i] + td, int(diffs[i] // step - 1), td)}, between line "
                f"{line_no[i]} ({idx[i].isoformat()}) and line {line_no[i + 1]} "
                f"({idx[i + 1].isoformat()})"
            )
        else:
            first = (
                f"{_missing(idx[-1] + td, n_after, td)} at the end of year {idx[-1].year} "
                f"(the file ends at line {line_no[-1]} with {idx[-1].isoformat()})"
            )
        raise WeatherError(
            f"{name}: gap in the time series: expected a uniform step of {_fmt_step(step)}; "
            f"{n_missing} missing row(s) in {n_gaps} gap(s); first gap: {first}. Fix the file "
            f"or {_FILL_HINT}."
        )
    n_nan = int(df.isna().to_numpy().sum())
    if n_nan and not fill_gaps:
        parts = []
        for col in df.columns[df.isna().any()]:
            where = np.flatnonzero(df[col].isna().to_numpy())
            parts.append(
                f"'{col}' {where.size} (first at line {line_no[where[0]]}, "
                f"{idx[where[0]].isoformat()})"
            )
        raise WeatherError(
            f"{name}: {n_nan} NaN / empty value(s) in column(s) {'; '.join(parts)}. Fill them "
            f"in the file or {_FILL_HINT}."
        )
    filled = ""
    if fill_gaps and (n_missing or n_nan):
        df, filled = _fill(df, td, n_before, n_after, n_missing, n_nan, name)
        line_no = None
    _check_units(df, line_no, name)
    for col in _IRRADIANCE_COLUMNS:
        if col in df.columns:
            df[col] = df[col].clip(lower=0.0)
    df.index.name = "time"
    df.attrs["filled"] = filled
    return df


def _fill(
    df: pd.DataFrame,
    td: pd.Timedelta,
    n_before: int,
    n_after: int,
    n_missing: int,
    n_nan: int,
    name: str,
) -> tuple[pd.DataFrame, str]:
    empty = [c for c in df.columns if df[c].isna().all()]
    if empty:
        raise WeatherError(
            f"{name}: column(s) {empty} have no values at all, so they cannot be interpolated; "
            "fix the file."
        )
    attrs = dict(df.attrs)
    grid = pd.date_range(df.index[0] - n_before * td, df.index[-1] + n_after * td, freq=td)
    grid.name = "time"
    out = df.reindex(grid)
    n_edge = int(out.ffill().isna().to_numpy().sum() + out.bfill().isna().to_numpy().sum())
    out = out.interpolate(method="time", limit_area="inside").ffill().bfill()
    out.attrs = attrs
    parts = []
    if n_missing:
        parts.append(f"{n_missing} missing row(s)")
    if n_nan:
        parts.append(f"{n_nan} NaN value(s)")
    text = f"filled {' and '.join(parts)} by linear time interpolation"
    if n_edge:
        text += f" ({n_edge} value(s) outside a column's first..last valid value hold the nearest)"
    return out, text


def _year_edge_missing(idx: pd.DatetimeIndex, td: pd.Timedelta) -> tuple[int, int]:
    """Rows missing at the start/end of a file that spans 1 January .. 31 December."""
    first, last = idx[0], idx[-1]
    if not (
        first.year == last.year
        and (first.month, first.day) == (1, 1)
        and (last.month, last.day) == (12, 31)
    ):
        return 0, 0
    y0 = first.replace(month=1, day=1, hour=0, minute=0, second=0, microsecond=0, nanosecond=0)
    y1 = y0.replace(year=y0.year + 1)
    return int((first - y0) // td), int(max((y1 - (last + td)) // td, 0))


def _check_units(df: pd.DataFrame, line_no: np.ndarray | None, name: str) -> None:
    def _where(mask: np.ndarray) -> str:
        i = int(np.flatnonzero(mask)[0])
        line = f"line {line_no[i]}, " if line_no is not None else ""
        return f"{line}{df.index[i].isoformat()}"

    def at(mask: np.ndarray) -> str:
        return f"first at {_where(mask)}; {int(mask.sum())} row(s)"

    for col in _IRRADIANCE_COLUMNS:
        if col not in df.columns:
            continue
        v = df[col].to_numpy()
        vmax = float(np.nanmax(v))
        if vmax > IRRADIANCE_MAX_W_M2:
            raise WeatherError(
                f"{name}: column '{col}' reaches {vmax:g} W/m2 ({at(v > IRRADIANCE_MAX_W_M2)}"
                f" above {IRRADIANCE_MAX_W_M2:g} W/m2), which is physically implausible; "
                "expected W/m2. Check the units and scaling of the column."
            )
        if col != "dhi" and 0.0 < vmax < 2.0:
            raise WeatherError(
                f"{name}: column '{col}' has a maximum of {vmax:g} (at {_where(v == vmax)}); this "
                "looks like kW/m2; expected W/m2. Multiply the column by 1000."
            )
        low = v < IRRADIANCE_CLIP_W_M2
        if low.any():
            raise WeatherError(
                f"{name}: column '{col}' goes down to {float(np.nanmin(v)):g} W/m2 "
                f"({at(low)} below {IRRADIANCE_CLIP_W_M2:g} W/m2). Small night offsets "
                f"down to {IRRADIANCE_CLIP_W_M2:g} W/m2 are clipped to 0, but these are too "
                "negative to be irradiance in W/m2; check the column."
            )
    t = df["temp_air"].to_numpy()
    lo, hi = TEMP_AIR_RANGE_C
    out = (t < lo) | (t > hi)
    if out.any():
        tmin, tmax = float(np.nanmin(t)), float(np.nanmax(t))
        if tmax > hi and (tmin - 32) * 5 / 9 >= lo and (tmax - 32) * 5 / 9 <= hi:
            hint = "looks like °F; expected °C. Convert with (T - 32) * 5 / 9."
        elif tmin >= lo + 273.15 and tmax <= hi + 273.15:
            hint = "looks like kelvin; expected °C. Subtract 273.15."
        else:
            hint = "expected °C; check the column."
        raise WeatherError(
            f"{name}: column 'temp_air' ranges from {tmin:g} to {tmax:g} ({at(out)} "
            f"outside [{lo:g}, {hi:g}] °C); this {hint}"
        )
    w = df["wind_speed"].to_numpy()
    if (w < 0).any():
        raise WeatherError(
            f"{name}: column 'wind_speed' has negative values down to {float(np.nanmin(w)):g} "
            f"({at(w < 0)}); wind speed must be >= 0 m/s. Check the column."
        )
    if (w > WIND_SPEED_MAX_M_S).any():
        raise WeatherError(
            f"{name}: column 'wind_speed' reaches {float(np.nanmax(w)):g} "
            f"({at(w > WIND_SPEED_MAX_M_S)} above {WIND_SPEED_MAX_M_S:g} m/s); "
            "expected m/s (km/h or mph?). Convert the column to m/s."
        )


# --------------------------------------------------------------------------------------------
# resampling and slicing
# --------------------------------------------------------------------------------------------


def resample_weather(df: pd.DataFrame, step_s: int) -> pd.DataFrame:
    """Resample a uniform weather table to another uniform step.

    Each source row is the value over its interval ``[t, t + source step)``.

    * Finer step (``step_s`` < source step): sample-and-hold. Each new step takes the value of
      the source interval it starts in, so a source value is repeated over the finer steps it
      covers (this is how the bundled 10-min Irma file was made from 30-min NSRDB data). The
      result has every new step that starts in the source's span
      ``[first, last + source step)``. Energy (e.g. the GHI sum times the step) is preserved
      exactly when ``step_s`` divides the source step; otherwise a new step straddling two
      source intervals takes the first one's value, and the last new step may reach past the
      source's end (holding the last value).
    * Coarser step: time-weighted mean over each new interval ``[t, t + step_s)``, starting at
      the first timestamp; a trailing incomplete interval is dropped. Energy is preserved over
      the intervals kept.

    Parameters
    ----------
    df : pandas.DataFrame
        Numeric weather table with a uniform tz-aware DatetimeIndex (e.g. from
        :func:`read_weather`).
    step_s : int
        New step [s], > 0.

    Returns
    -------
    pandas.DataFrame
        Same columns, new uniform index named ``time``; ``attrs`` are kept and
        ``attrs["resampled"]`` describes the operation. Same step: a copy.

    Raises
    ------
    WeatherError
        If ``step_s`` is not a positive integer, the data are not uniform, or (coarser) the data
        are shorter than one new step.
    """
    name = _source(df)
    if int(step_s) != step_s or step_s <= 0:
        raise WeatherError(
            f"{name}: step_s must be a positive whole number of seconds, got {step_s}."
        )
    step_s = int(step_s)
    src = _uniform_step(df, name)
    if step_s == src:
        return df.copy()
    idx = df.index
    if step_s < src:
        out = _hold(df, src, step_s)
        how = "sample-and-hold"
    else:
        g = math.gcd(src, step_s)
        fine = _hold(df, src, g) if g < src else df
        k = step_s // g
        n = len(fine) // k
        if n == 0:
            raise WeatherError(
                f"{name}: the data span {len(df) * src} s, shorter than one step of "
                f"{_fmt_step(step_s)}; cannot average to that step."
            )
        vals = fine.to_numpy(dtype=float)[: n * k].reshape(n, k, -1).mean(axis=1)
        new = pd.DatetimeIndex(idx[0] + pd.to_timedelta(np.arange(n) * step_s, unit="s"))
        out = pd.DataFrame(vals, index=new, columns=df.columns)
        how = "time-weighted mean"
    out.index.name = "time"
    out.attrs = dict(df.attrs)
    out.attrs["resampled"] = f"from {_fmt_step(src)} to {_fmt_step(step_s)} by {how}"
    return out


def _hold(df: pd.DataFrame, src: int, step_s: int) -> pd.DataFrame:
    idx = df.index
    end = idx[-1] + pd.Timedelta(seconds=src)
    n = -int(-(end - idx[0]) // pd.Timedelta(seconds=step_s))  # new steps starting before end
    new = pd.DatetimeIndex(idx[0] + pd.to_timedelta(np.arange(n) * step_s, unit="s"))
    pos = idx.searchsorted(new, side="right") - 1
    out = df.iloc[pos].copy()
    out.index = new
    return out


def select_period(
    df: pd.DataFrame, start: pd.Timestamp | dt.datetime, n_steps: int, step_s: int
) -> pd.DataFrame:
    """Rows of the simulation period ``[start, start + n_steps * step_s)``.

    Parameters
    ----------
    df : pandas.DataFrame
        Weather table with a tz-aware DatetimeIndex (e.g. from :func:`read_weather`).
    start : pandas.Timestamp or datetime.datetime
        First interval start. A naive value is taken to be in the data's time zone.
    n_steps : int
        Number of steps, > 0.
    step_s : int
        Simulation step [s]; must equal the data's step.

    Returns
    -------
    pandas.DataFrame
        Exactly ``n_steps`` rows (a copy), starting at ``start``.

    Raises
    ------
    WeatherError
        If the data's step differs from ``step_s`` (resample with :func:`resample_weather`),
        ``start`` is not on the data's time grid, or the data do not cover the whole period.
    """
    name = _source(df)
    if int(n_steps) != n_steps or n_steps <= 0:
        raise WeatherError(f"{name}: n_steps must be a positive whole number, got {n_steps}.")
    n_steps = int(n_steps)
    data_step = infer_step_s(df)
    if data_step != step_s:
        raise WeatherError(
            f"{name}: the weather step is {_fmt_step(data_step)} but the simulation step is "
            f"{_fmt_step(step_s)}; resample first with resample_weather(df, {step_s}) or change "
            "the simulation step."
        )
    idx = df.index
    tz = idx.tz
    if tz is None:
        raise WeatherError(
            f"{name}: the weather index has no time zone; read the data with read_weather."
        )
    t0 = pd.Timestamp(start)
    t0 = t0.tz_localize(tz) if t0.tz is None else t0.tz_convert(tz)
    td = pd.Timedelta(seconds=step_s)
    if (t0 - idx[0]) % td != pd.Timedelta(0):
        below = idx[0] + ((t0 - idx[0]) // td) * td
        raise WeatherError(
            f"{name}: start {t0.isoformat()} is not on the data's {_fmt_step(step_s)} grid "
            f"(nearest grid times {below.isoformat()} and {(below + td).isoformat()}); "
            "choose a start on the grid."
        )
    needed = pd.DatetimeIndex(t0 + pd.to_timedelta(np.arange(n_steps) * step_s, unit="s"))
    have = needed.isin(idx)
    if not have.all():
        n_before = int((needed < idx[0]).sum())
        n_after = int((needed > idx[-1]).sum())
        n_inside = int((~have).sum()) - n_before - n_after
        detail = []
        if n_before:
            detail.append(f"{n_before} before the data start")
        if n_after:
            detail.append(f"{n_after} after the data end")
        if n_inside:
            detail.append(f"{n_inside} in gaps inside the data")
        raise WeatherError(
            f"{name}: the period needs {n_steps} step(s) of {_fmt_step(step_s)} from "
            f"{t0.isoformat()} to {(t0 + n_steps * td).isoformat()}, but the data cover "
            f"{idx[0].isoformat()} to {(idx[-1] + td).isoformat()} ({len(idx)} rows); "
            f"{int((~have).sum())} step(s) missing ({', '.join(detail)}). Choose a period "
            "inside the data, or use a longer weather file (e.g. the bundled year file)."
        )
    out = df.loc[needed].copy()
    out.attrs = dict(df.attrs)
    return out


# --------------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------------


def _source(df: pd.DataFrame) -> str:
    return str(df.attrs.get("source", "weather data"))


def _diffs_s(idx: pd.Index, name: str) -> np.ndarray:
    if not isinstance(idx, pd.DatetimeIndex):
        raise WeatherError(
            f"{name}: the weather table needs a DatetimeIndex, got {type(idx).__name__}."
        )
    if len(idx) < 2:
        raise WeatherError(
            f"{name}: {len(idx)} row(s); at least 2 are needed to know the time step."
        )
    return np.round((idx[1:] - idx[:-1]).total_seconds().to_numpy()).astype(np.int64)


def _uniform_step(df: pd.DataFrame, name: str) -> int:
    diffs = _diffs_s(df.index, name)
    step = infer_step_s(df)
    bad = np.flatnonzero(diffs != step)
    if bad.size:
        i = bad[0]
        raise WeatherError(
            f"{name}: the time step is not uniform: {_fmt_step(step)} expected but "
            f"{_fmt_step(int(diffs[i]))} after {df.index[i].isoformat()} ({bad.size} place(s)); "
            "read the file with fill_gaps=True (CLI: --fill) first."
        )
    return step


def _missing(first: pd.Timestamp, k: int, td: pd.Timedelta) -> str:
    if k == 1:
        return f"1 missing row at {first.isoformat()}"
    return f"{k} missing rows from {first.isoformat()} to {(first + (k - 1) * td).isoformat()}"


def _fmt_step(step_s: int) -> str:
    if step_s % 3600 == 0:
        return f"{step_s} s ({step_s // 3600} h)"
    if step_s % 60 == 0:
        return f"{step_s} s ({step_s // 60} min)"
    return f"{step_s} s"
