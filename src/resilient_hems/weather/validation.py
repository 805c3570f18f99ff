"""Checks of a parsed weather table: order, uniqueness and uniform step of its timestamps,
finite values, plausible units; gap filling on request."""

from __future__ import annotations

import numpy as np
import pandas as pd

from resilient_hems.weather.common import (
    FILL_HINT,
    IRRADIANCE_COLUMNS,
    WeatherError,
    fmt_step,
    missing_rows,
)
from resilient_hems.weather.timegrid import infer_step_s, step_diffs_s

#: Irradiance above this [W/m2] is physically implausible at the surface.
IRRADIANCE_MAX_W_M2 = 1500.0


#: Irradiance at or above this [W/m2] (but below 0) is a sensor/model night offset: clipped to 0.
IRRADIANCE_CLIP_W_M2 = -10.0


#: Plausible air temperature range [degC].
TEMP_AIR_RANGE_C = (-60.0, 60.0)


#: Plausible wind speed upper bound [m/s].
WIND_SPEED_MAX_M_S = 75.0


YEAR_END_HOLD_MAX_S = 3600
"""Rows missing at the end of a file that spans 1 January .. 31 December, up to this long
[s], are not a gap: they hold the file's last row (NSRDB year files lack their last row, the
bundled year its 23:45 on 31 December), and a period that uses them says so
(:func:`select_period`, a :class:`WeatherPadding` warning). A longer tail is a gap, as are
rows missing at the start of the year; ``fill_gaps`` interpolates both as before."""


def validate(df: pd.DataFrame, line_no: np.ndarray, name: str, fill_gaps: bool) -> pd.DataFrame:
    idx = df.index
    if len(idx) < 2:
        raise WeatherError(
            f"{name}: only {len(idx)} data row(s); at least 2 are needed to know the time step."
        )
    diffs = step_diffs_s(idx, name)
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
            f"{name}: irregular time step: the modal step is {fmt_step(step)} but line "
            f"{line_no[i]} ({idx[i].isoformat()}) is {fmt_step(int(diffs[i - 1]))} after the "
            f"previous row; {off.size} such place(s). Put the data on a uniform grid first."
        )
    td = pd.Timedelta(seconds=step)
    gaps = np.flatnonzero(diffs > step)
    n_inside = int((diffs[gaps] // step - 1).sum())
    n_before, n_after = _year_edge_missing(idx, td)
    n_held = n_after if not fill_gaps and n_after * step <= YEAR_END_HOLD_MAX_S else 0
    n_after -= n_held
    n_missing = n_inside + n_before + n_after
    if n_missing and not fill_gaps:
        n_gaps = gaps.size + (n_before > 0) + (n_after > 0)
        if n_before:
            first = (
                f"{missing_rows(idx[0] - n_before * td, n_before, td)} at the start of year "
                f"{idx[0].year} (the file starts at line {line_no[0]} with {idx[0].isoformat()})"
            )
        elif gaps.size:
            i = gaps[0]
            first = (
                f"{missing_rows(idx[i] + td, int(diffs[i] // step - 1), td)}, between line "
                f"{line_no[i]} ({idx[i].isoformat()}) and line {line_no[i + 1]} "
                f"({idx[i + 1].isoformat()})"
            )
        else:
            first = (
                f"{missing_rows(idx[-1] + td, n_after, td)} at the end of year {idx[-1].year} "
                f"(the file ends at line {line_no[-1]} with {idx[-1].isoformat()})"
            )
        raise WeatherError(
            f"{name}: gap in the time series: expected a uniform step of {fmt_step(step)}; "
            f"{n_missing} missing row(s) in {n_gaps} gap(s); first gap: {first}. Fix the file "
            f"or {FILL_HINT}."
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
            f"in the file or {FILL_HINT}."
        )
    filled = ""
    if fill_gaps and (n_missing or n_nan):
        df, filled = _fill(df, td, n_before, n_after, n_missing, n_nan, name)
        line_no = None
    _check_units(df, line_no, name)
    for col in IRRADIANCE_COLUMNS:
        if col in df.columns:
            df[col] = df[col].clip(lower=0.0)
    df.index.name = "time"
    df.attrs["filled"] = filled
    return _hold_year_end(df, td, n_held) if n_held else df


def _hold_year_end(df: pd.DataFrame, td: pd.Timedelta, n: int) -> pd.DataFrame:
    """``df`` with ``n`` rows after its last (to the end of its year) holding the last row;
    ``attrs["held_from"]`` is where they start and ``attrs["held"]`` says what was done."""
    attrs = dict(df.attrs)
    last = df.index[-1]
    grid = pd.date_range(df.index[0], last + n * td, freq=td, name="time")
    out = df.reindex(grid).ffill()
    out.attrs = attrs
    out.attrs["held_from"] = (last + td).isoformat()
    out.attrs["held"] = (f"the file ends at {(last + td).isoformat()}, {n} row(s) short of the "
                         f"end of year {last.year}; those rows hold its last row "
                         f"({last.isoformat()})")
    return out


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

    for col in IRRADIANCE_COLUMNS:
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
