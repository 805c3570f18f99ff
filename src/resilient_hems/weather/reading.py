"""Reading weather files: the project's headed CSV (``time`` column, ISO 8601 with UTC
offset, optionally gzip), NSRDB PSM v3 CSV downloads (via pvlib) and the bundled files."""

from __future__ import annotations

import csv
import datetime as dt
import gzip
import io
import math
import re
import zlib
from collections.abc import Callable
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path

import numpy as np
import pandas as pd

from resilient_hems.userfiles import (
    NotRegularFile,
    TooLarge,
    fmt_bytes,
    gunzip_at_most,
    read_regular_file,
)
from resilient_hems.weather.common import (
    COLUMN_UNITS,
    FILL_HINT,
    REQUIRED_COLUMNS,
    WeatherError,
    fmt_offset,
)
from resilient_hems.weather.sun import check_sun_rows
from resilient_hems.weather.validation import validate

BUNDLED_IRMA = "gainesville_irma_2017-09-11_8days_10min.csv.gz"
"""Bundled file: Gainesville FL, 2017-09-11 .. 09-18 (Hurricane Irma), 10-min, UTC-05:00."""


BUNDLED_YEAR = "gainesville_2017_15min.csv.gz"
"""Bundled file: Gainesville FL, all of 2017 at 15 min, UTC-05:00 (its last row, 23:45 on 31
December, is missing in the source: it holds the 23:30 row, with a warning when a run uses
it, see :data:`~resilient_hems.weather.validation.YEAR_END_HOLD_MAX_S`)."""


MAX_WEATHER_BYTES = 256 << 20
"""Largest weather text read [B]: a plain file's size, or what a gzip file inflates to
(inflated in chunks, refused as soon as it passes this). A year at 1-min steps is about
50 MB with the bundled year's 18 columns, 30 MB with the 5 required ones."""


MAX_WEATHER_GZIP_BYTES = 64 << 20
"""Largest gzip weather file read [B], as stored: a year at 1-min steps is about 7 MB."""


_NA_STRINGS = ("nan", "na", "n/a", "null", "none", "-")
"""Cell texts (case-insensitive, besides the empty cell) that mark a missing value. They are
the only ones: pandas' own longer list is switched off, so that text such as ``#N/A`` or
``n/a W`` is reported as text rather than silently read as a missing value."""


_MISSING_HINT = (
    "if a value is missing, leave its cell empty (or write one of "
    + ", ".join(f"'{s}'" for s in _NA_STRINGS) + ")"
)


_PSM3_DATE_COLUMNS = ("Year", "Month", "Day", "Hour", "Minute")


_PSM3_INT_COLUMNS = (*_PSM3_DATE_COLUMNS, "Cloud Type", "Fill Flag")
"""Columns pvlib reads as integers: a missing or fractional value there is refused by us,
by name and line, before pvlib would fail on it."""


_PVLIB_TO_NSRDB = {
    "ghi_clear": "clearsky_ghi",
    "dhi_clear": "clearsky_dhi",
    "dni_clear": "clearsky_dni",
    "temp_dew": "dew_point",
}


YEARS = (1900, 2100)
"""Years a weather timestamp may have: the instrumental era and the near future. Outside
them the year is a mistake (two-digit years, spreadsheet serial numbers) and pandas' and the
calendar's arithmetic would fail on it."""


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


def read_weather(
    path: str | Path | None = None,
    *,
    fill_gaps: bool = False,
    latitude_deg: float | None = None,
    longitude_deg: float | None = None,
) -> pd.DataFrame:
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

    Checks, each raising :class:`WeatherError`: the file exists, is a regular file (not a
    FIFO, device or directory) of at most :data:`MAX_WEATHER_BYTES` (a gzip file: at most
    :data:`MAX_WEATHER_GZIP_BYTES`, inflating to at most :data:`MAX_WEATHER_BYTES`), and
    parses; the columns in
    :data:`REQUIRED_COLUMNS` are present; values are finite numbers (a cell that is text is
    quoted as text; only an empty cell or one of ``nan, na, n/a, null, none, -``, in any case,
    is a missing value); timestamps parse as ISO 8601, carry one single UTC offset, are unique
    and increasing, and lie on a uniform step; no missing values;
    plausible units (GHI/DNI/DHI in W/m2 and at most 1500 W/m2, ``temp_air`` in [-60, 60] degC,
    ``wind_speed`` in [0, 75] m/s). A GHI or DNI column whose maximum is above 0 but below
    2 W/m2 is taken to be in kW/m2 (so a file that holds only twilight hours is refused).
    A file whose first row is on 1 January and last row on 31 December of the same year must
    cover that whole year: missing rows at its start count as a gap, and so do those at its
    end unless they are at most an hour (``YEAR_END_HOLD_MAX_S``): those hold the last row,
    and a period that uses them says so (:class:`WeatherPadding`). Irradiance values
    in [-10, 0) W/m2 (night offsets) are clipped to 0; more negative values are an error.
    Extra columns whose cells are mostly text are dropped (their names go to
    ``df.attrs["dropped_columns"]``); text in a column that is required or mostly numbers is
    an error. Given the site, irradiance must not show daylight at night
    (:func:`check_sun`: shifted timestamps are refused, naming the likely shift).

    Parameters
    ----------
    path : str or pathlib.Path or None, optional
        Weather file. ``None`` or ``""`` reads the bundled Irma week (:data:`BUNDLED_IRMA`);
        the bare name of a bundled file (e.g. :data:`BUNDLED_YEAR`) reads that file.
    fill_gaps : bool, optional
        Instead of failing on gaps and NaN values, reindex to the uniform step and fill them by
        linear interpolation in time (rows beyond the first/last row hold the nearest value).
        What was filled is described in ``df.attrs["filled"]``. Default False.
    latitude_deg, longitude_deg : float or None, optional
        The site [deg north, deg east (negative west of Greenwich)], for the solar check
        (:func:`check_sun`, after filling). Both None (the default) skip it; give both or
        neither.

    Returns
    -------
    pandas.DataFrame
        Float columns, at least ``ghi`` [W/m2], ``dni`` [W/m2], ``temp_air`` [degC] and
        ``wind_speed`` [m/s], plus any other numeric columns of the file; a tz-aware, sorted,
        uniform :class:`pandas.DatetimeIndex` named ``time`` (interval start). ``attrs`` holds
        ``source`` (file name), ``format`` (``"csv"`` or ``"psm3"``), ``filled`` (``""`` if
        nothing was filled), for rows held past a year's end ``held_from`` (the first one's
        time) and ``held`` (what was done) and, for PSM3, ``metadata`` (pvlib's metadata dict).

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
    if (latitude_deg is None) != (longitude_deg is None):
        raise WeatherError(
            f"{name}: got latitude_deg={latitude_deg!r} and longitude_deg={longitude_deg!r}; "
            "give both for the solar check, or neither to skip it."
        )
    lines = pd.Series(line_no, index=df.index)  # a step's line, found by time after filling
    df = validate(df, line_no, name, fill_gaps)
    df.attrs["source"] = name
    df.attrs["format"] = fmt
    if meta is not None:
        df.attrs["metadata"] = meta
    if latitude_deg is not None and longitude_deg is not None:
        check_sun_rows(df, latitude_deg, longitude_deg, lines)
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
    return p, p.name


def _read_text(source: Traversable | Path, name: str) -> str:
    try:
        raw = (read_regular_file(source, MAX_WEATHER_BYTES) if isinstance(source, Path)
               else source.read_bytes())  # a bundled file inside a zip archive
        if raw[:2] == b"\x1f\x8b":
            if len(raw) > MAX_WEATHER_GZIP_BYTES:
                raise TooLarge(f"the gzip file is {fmt_bytes(len(raw))}, more than the limit "
                               f"of {fmt_bytes(MAX_WEATHER_GZIP_BYTES)}")
            raw = gunzip_at_most(raw, MAX_WEATHER_BYTES)
    except NotRegularFile as exc:
        raise WeatherError(
            f"{name}: cannot read '{source}': {exc}; give the path of a weather CSV."
        ) from None
    except TooLarge as exc:
        raise WeatherError(
            f"{name}: {exc} for a weather file (a year at 1-min steps is about 50 MB of "
            "text, 7 MB as gzip); give a shorter period or a coarser step, or check that "
            "this is a weather file."
        ) from None
    except (EOFError, zlib.error, gzip.BadGzipFile) as exc:
        raise WeatherError(
            f"{name}: the file looks gzip-compressed but cannot be decompressed ({exc}); "
            "it may be truncated, download or copy it again."
        ) from exc
    except OSError as exc:
        raise WeatherError(f"{name}: cannot read the file ({exc}); check its permissions.") from exc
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
        # keep_default_na=False: every cell stays text, so that _classify alone decides what
        # is missing (pandas would turn '#N/A', 'NULL', '<NA>', ... into NaN unseen)
        raw = pd.read_csv(
            io.StringIO(text), dtype=str, skip_blank_lines=False, keep_default_na=False
        )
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
    raw = raw.fillna("").apply(lambda col: col.str.strip())  # short rows give NaN
    line_no = np.arange(len(raw)) + 2  # line 1 is the header
    keep = ~(raw == "").all(axis=1).to_numpy()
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
    # parse first: a time that is not a date at all must be quoted as unparseable, not as one
    # lacking an offset (naive times parse here, as UTC, and are caught just below)
    parsed = pd.to_datetime(text, format="ISO8601", errors="coerce", utc=True)
    # pandas also reads 'now' and 'today': a timestamp in a file starts with its year
    bad = np.flatnonzero((parsed.isna() | ~text.str.match(r"\d")).to_numpy())
    if bad.size:
        i = bad[0]
        raise WeatherError(
            f"{name}: column 'time', line {line_no[i]}: '{text.iloc[i]}' cannot be parsed as "
            f"a date and time ({bad.size} of {len(text)} row(s) unparseable). Write ISO 8601 "
            "timestamps with their UTC offset, year-month-day and a 24-hour clock, e.g. "
            "2017-09-11T00:00:00-05:00."
        )
    years = parsed.dt.year.to_numpy()
    odd = np.flatnonzero((years < YEARS[0]) | (years > YEARS[1]))
    if odd.size:
        i = odd[0]
        raise WeatherError(
            f"{name}: column 'time', line {line_no[i]}: '{text.iloc[i]}' is in year "
            f"{years[i]}, outside {YEARS[0]}..{YEARS[1]} ({odd.size} row(s)); check the year "
            "and write all four digits, e.g. 2017-09-11T00:00:00-05:00."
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
    """Convert text columns to float. Text in a required column, or in one that is mostly
    numbers, is an error; other columns with text (notes, flags) are dropped."""
    out: dict[str, pd.Series] = {}
    dropped: list[str] = []
    problems: list[_BadCells] = []
    for col in raw.columns:
        values, missing, bad = _classify(raw[col])
        if bad.any():
            n_numbers = int((~missing & ~bad).sum())
            if col not in REQUIRED_COLUMNS and n_numbers <= bad.sum():
                dropped.append(col)
                continue
            problems.append(_BadCells(col, raw[col], bad))
        out[col] = pd.Series(values)
    if problems:
        raise WeatherError(_bad_cells_message(name, problems, lambda i: (
            f"line {line_no[i]} ({index[i].isoformat()})"
        )))
    df = pd.DataFrame(out)
    df.attrs["dropped_columns"] = dropped
    return df


def _classify(text: pd.Series) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells of a column (stripped text) as (values, missing, bad): values [float, NaN where
    missing or bad], missing cells (empty or one of _NA_STRINGS), bad ones (text or an
    infinite number)."""
    missing = ((text == "") | text.str.lower().isin(_NA_STRINGS)).to_numpy()
    values = pd.to_numeric(text.where(~missing), errors="coerce").to_numpy(dtype=float)
    bad = ~missing & ~np.isfinite(values)
    return np.where(bad, np.nan, values), missing, bad


class _BadCells:
    """The cells of one column that are text or infinite, for the message."""

    def __init__(self, col: str, text: pd.Series, bad: np.ndarray) -> None:
        self.col = col
        self.rows = np.flatnonzero(bad)
        self.first = str(text.iloc[self.rows[0]])


def _bad_cells_message(
    name: str, problems: list[_BadCells], where: Callable[[int], str], layout: str = ""
) -> str:
    """One message for text in numeric columns: the first bad cell in file order, quoted
    with its place (``where(row)``), and how many there are per column."""
    p = min(problems, key=lambda q: q.rows[0])
    i = int(p.rows[0])
    try:
        infinite = math.isinf(float(p.first))
    except ValueError:
        infinite = False
    what = "is infinite, not a finite number" if infinite else "is text, not a number"
    counts = "; ".join(f"'{q.col}' {q.rows.size}" for q in problems)
    unit = COLUMN_UNITS.get(p.col.lower())
    as_number = f"a plain number in {unit}" if unit else "a plain number"
    return (
        f"{name}: {layout}column '{p.col}', {where(i)}: '{p.first}' {what}. Cells that "
        f"are not finite numbers, by column: {counts}. Write each value as {as_number} (no "
        f"unit or other text, '.' as decimal point); {_MISSING_HINT} and {FILL_HINT}."
    )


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
    for key in ("Latitude", "Longitude"):  # only kept as metadata: the site is configured
        meta[key] = meta.get(key) if _is_float(meta.get(key)) else "nan"
    cells, line_no = _psm3_cells(lines, name, int(tz_h))
    head = io.StringIO()
    writer = csv.writer(head, lineterminator="\n")
    writer.writerow(meta.keys())
    writer.writerow(meta.values())
    writer.writerow(cells.columns)
    writer.writerows(cells.itertuples(index=False))
    try:
        data, metadata = read_nsrdb_psm4(io.StringIO(head.getvalue()), map_variables=True)
    except (ValueError, KeyError, TypeError, pd.errors.ParserError) as exc:
        raise WeatherError(
            f"{name}: cannot read as an NSRDB PSM3 file ({type(exc).__name__}: {exc}); "
            "download it again from the NSRDB."
        ) from exc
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
    data.attrs["dropped_columns"] = []
    return data, line_no, metadata


def _psm3_cells(lines: list[str], name: str, tz_h: int) -> tuple[pd.DataFrame, np.ndarray]:
    """The data block of a PSM3 file as checked text for pvlib: every cell a finite number
    (text is refused, by column, line and time) and missing values as empty cells; pvlib's
    integer columns complete, and every row a valid date. Also each row's line number."""
    header = _csv_fields(lines[2])
    keep = [j for j, h in enumerate(header) if h]  # Excel's blank trailing columns, as pvlib
    rows, numbers = [], []
    for k in range(3, len(lines)):
        if lines[k].strip():
            fields = _csv_fields(lines[k])
            if any(fields[len(header):]):
                raise WeatherError(
                    f"{name}: NSRDB PSM3 line {k + 1} has {len(fields)} fields but the header "
                    f"(line 3) has {len(header)}; fix the line or download the file again."
                )
            rows.append([fields[j] if j < len(fields) else "" for j in keep])
            numbers.append(k + 1)
    if not rows:
        raise WeatherError(f"{name}: NSRDB PSM3 file with a header but no data rows.")
    line_no = np.array(numbers)
    names = [header[j] for j in keep]
    dup = sorted({c for c in names if names.count(c) > 1})
    if dup:
        raise WeatherError(
            f"{name}: NSRDB PSM3 header (line 3) repeats the column name(s) {dup}; rename or "
            "remove the duplicates, or download the file again."
        )
    cells = pd.DataFrame(rows, columns=names, dtype=str)
    absent = [c for c in _PSM3_DATE_COLUMNS if c not in cells.columns]
    if absent:
        raise WeatherError(
            f"{name}: NSRDB PSM3 header (line 3) lacks the date column(s) {absent}; download "
            "the file again from the NSRDB."
        )
    checked: dict[str, np.ndarray] = {}
    problems: list[_BadCells] = []
    for col in cells.columns:
        values, missing, bad = _classify(cells[col])
        if bad.any():
            problems.append(_BadCells(col, cells[col], bad))
        checked[col] = values
        cells[col] = cells[col].where(~missing, "")  # pvlib reads an empty cell as NaN
    when = _psm3_times(checked, tz_h)

    def where(i: int) -> str:
        return f"line {line_no[i]}" + (f" ({when[i]})" if when[i] else "")

    if problems:
        raise WeatherError(_bad_cells_message(name, problems, where, "NSRDB PSM3 "))
    for col in (c for c in _PSM3_INT_COLUMNS if c in checked):
        v = checked[col]
        wrong = np.flatnonzero(np.isnan(v) | (v != np.round(v)))
        if wrong.size:
            i = int(wrong[0])
            value = f"'{cells[col].iloc[i]}'" if cells[col].iloc[i] else "an empty cell"
            raise WeatherError(
                f"{name}: NSRDB PSM3 column '{col}', {where(i)}: {value} is not a whole number "
                f"({wrong.size} such cell(s)); this column must hold whole numbers in every "
                "row. Fix the cells or download the file again."
            )
    invalid = np.flatnonzero(when == "")
    if invalid.size:
        i = int(invalid[0])
        date = "/".join(cells[c].iloc[i] for c in _PSM3_DATE_COLUMNS)
        raise WeatherError(
            f"{name}: NSRDB PSM3 line {line_no[i]}: Year/Month/Day/Hour/Minute {date} is not a "
            f"valid date and time in {YEARS[0]}..{YEARS[1]} ({invalid.size} such row(s)); fix "
            "it or download the file again."
        )
    for col in (c for c in _PSM3_INT_COLUMNS if c in checked):
        cells[col] = [str(int(x)) for x in checked[col]]  # pvlib's int parsing refuses '9.0'
    return cells, line_no


def _psm3_times(values: dict[str, np.ndarray], tz_h: int) -> np.ndarray:
    """ISO 8601 text of each row's date columns in the file's offset ("" if not a date)."""
    parts = pd.DataFrame({c.lower(): values[c] for c in _PSM3_DATE_COLUMNS})
    year = parts["year"].to_numpy()
    parts.loc[~((year >= YEARS[0]) & (year <= YEARS[1])), "year"] = np.nan  # see YEARS
    stamps = pd.to_datetime(parts, errors="coerce")
    out = stamps.dt.strftime("%Y-%m-%dT%H:%M:%S").fillna("").to_numpy(dtype=object)
    suffix = fmt_offset(60 * tz_h)
    return np.array([f"{t}{suffix}" if t else "" for t in out], dtype=object)


def _is_float(value: str | None) -> bool:
    try:
        float(value or "")
    except ValueError:
        return False
    return True


def _int_or(value: str | None, default: int) -> str:
    try:
        return str(round(float(value))) if value not in (None, "") else str(default)
    except ValueError:
        return str(default)
