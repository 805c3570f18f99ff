"""Reading weather files: the project's headed CSV (``time`` column, ISO 8601 with UTC
offset, optionally gzip), NSRDB PSM v3 CSV downloads (via pvlib) and the bundled files."""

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

from resilient_hems.weather.common import FILL_HINT, REQUIRED_COLUMNS, WeatherError
from resilient_hems.weather.validation import validate

BUNDLED_IRMA = "gainesville_irma_2017-09-11_8days_10min.csv.gz"
"""Bundled file: Gainesville FL, 2017-09-11 .. 09-18 (Hurricane Irma), 10-min, UTC-05:00."""


BUNDLED_YEAR = "gainesville_2017_15min.csv.gz"
"""Bundled file: Gainesville FL, all of 2017 at 15 min, UTC-05:00 (its last row is missing in
the source, so it needs ``fill_gaps=True``)."""


_NA_STRINGS = ("nan", "na", "n/a", "null", "none", "-")


_PSM3_DATE_COLUMNS = ("Year", "Month", "Day", "Hour", "Minute")


_PVLIB_TO_NSRDB = {
    "ghi_clear": "clearsky_ghi",
    "dhi_clear": "clearsky_dhi",
    "dni_clear": "clearsky_dni",
    "temp_dew": "dew_point",
}


_OFFSET_RE = re.compile(r"\d{2}:\d{2}(?::\d{2}(?:[.,]\d+)?)?\s*(Z|[+-]\d{2}(?::?\d{2})?)$")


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
    df = validate(df, line_no, name, fill_gaps)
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
                f"{FILL_HINT}."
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
