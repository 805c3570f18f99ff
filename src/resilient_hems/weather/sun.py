"""Irradiance against the sun at the site.

Timestamps that are shifted (a wrong UTC offset, UTC written as local time, daylight-saving
time written with the standard offset, interval ends taken for starts) put daylight into
the night and would be simulated silently. :func:`check_sun` refuses irradiance at steps
when the sun is well below the horizon and names the shift that best explains it.
"""

from __future__ import annotations

import math
from numbers import Real
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from resilient_hems.weather.common import (
    IRRADIANCE_COLUMNS,
    WeatherError,
    fmt_offset,
    source_name,
)
from resilient_hems.weather.timegrid import infer_step_s

if TYPE_CHECKING:
    from pvlib.location import Location

SUN_NIGHT_ELEVATION_DEG = -5.0
"""A step is night when the sun's elevation [deg] is below this at its start, middle and
end. In the bundled NSRDB files (half-hourly values held over 10-/15-min steps, so a value
may describe a moment up to 20 min before its step) irradiance appears only in steps during
which the sun is above the horizon at some point, though at a step's start the sun is as low
as -2.2 deg. The 5 deg margin, about 23 min of the sun's motion near the horizon at 30 deg
latitude (13 deg/h), leaves room for other conventions (values for the middle or end of
their interval, clock drift, refraction), while a 1 h shift moves the sun by 13 deg there
and still puts daylight into clearly night steps."""

SUN_NIGHT_IRRADIANCE_W_M2 = 50.0
"""Irradiance [W/m2] above which a night step is daylight. With the sun 5 deg below the
horizon the sky gives well under 1 W/m2, and night sensor offsets are a few W/m2 (see
``IRRADIANCE_CLIP_W_M2``). The bundled files exceed 50 W/m2 only when the sun is at least
4.6 deg above the horizon during the step; shifted by 1 h they put 80 to 110 W/m2 into
night steps (6 or 7 steps of the Irma week, over 100 of the year), so any one such step is
refused."""

SUN_SHIFT_SEARCH_H = 12
"""The shift is searched over whole hours from -12 h to +12 h [h]: UTC offsets and the
usual mistakes (UTC for local time, daylight-saving time, interval ends for starts of
hourly data) are whole hours, and a day's profile cannot tell a shift of s from s - 24 h.
Whole hours also keep the estimate off the small lag of correct data: the bundled files
line up best with the sun 10-15 min early (NSRDB values describe the moment of their
label, and afternoon clouds), which would be named as a shift on the file's step."""

_GRID_S = 600
"""Resolution [s] of the cos-zenith curve the shift search interpolates: cos(zenith) is
smooth, so linear interpolation over 10 min is off by less than 1e-3."""


def check_sun(df: pd.DataFrame, latitude_deg: float, longitude_deg: float) -> None:
    """Refuse irradiance at night: daylight when the sun is below the horizon at the site.

    A step counts as night when the sun's elevation is below
    :data:`SUN_NIGHT_ELEVATION_DEG` at its start, middle and end (rows mark interval starts);
    a ``ghi``, ``dni`` or ``dhi`` value above :data:`SUN_NIGHT_IRRADIANCE_W_M2` at a night
    step is refused. The message names the column, the first such step and its value, how
    many there are, and the whole-hour shift of the timestamps that best lines the GHI
    profile up with the cosine of the solar zenith (searched over
    :data:`SUN_SHIFT_SEARCH_H`), with the mistake that usually causes it. NaN values are
    ignored. :func:`read_weather` runs this check when given the site.

    Parameters
    ----------
    df : pandas.DataFrame
        Weather table with a tz-aware :class:`pandas.DatetimeIndex` of at least two rows and
        a ``ghi`` column [W/m2] (``dni``, ``dhi`` [W/m2] are checked too when present);
        ``df.attrs["source"]`` names it in messages.
    latitude_deg : float
        Site latitude [deg north], in [-90, 90].
    longitude_deg : float
        Site longitude [deg east, negative west of Greenwich], in [-180, 180].

    Raises
    ------
    WeatherError
        If the site or the table cannot be checked, or irradiance shows daylight at night.
    """
    check_sun_rows(df, latitude_deg, longitude_deg, None)


def check_sun_rows(
    df: pd.DataFrame, latitude_deg: float, longitude_deg: float, lines: pd.Series | None
) -> None:
    """:func:`check_sun`, naming the file's line of the first offending step.

    Parameters
    ----------
    df, latitude_deg, longitude_deg
        As for :func:`check_sun`.
    lines : pandas.Series or None
        Line number in the file of each original row, indexed by its time (a time of ``df``
        that is not in it is a row added by filling); None names steps by time only.

    Raises
    ------
    WeatherError
        As :func:`check_sun`.
    """
    from pvlib.location import Location  # pvlib is slow to import; only this check needs it

    name = source_name(df)
    lat = _coordinate(latitude_deg, "latitude_deg", 90.0, "north", name)
    lon = _coordinate(longitude_deg, "longitude_deg", 180.0, "east", name)
    idx = df.index
    if not isinstance(idx, pd.DatetimeIndex) or idx.tz is None or not idx.is_monotonic_increasing:
        raise WeatherError(
            f"{name}: the solar check needs a time-zone-aware, increasing DatetimeIndex; read "
            "the data with read_weather."
        )
    cols = [c for c in IRRADIANCE_COLUMNS if c in df.columns]
    if "ghi" not in cols:
        raise WeatherError(
            f"{name}: the solar check needs a 'ghi' column [W/m2]; found {list(df.columns)}."
        )
    if not all(pd.api.types.is_numeric_dtype(df[c]) for c in cols):
        raise WeatherError(
            f"{name}: the solar check needs numeric irradiance columns {cols}; read the data "
            "with read_weather."
        )
    step_s = infer_step_s(df)
    location = Location(lat, lon)
    top = _highest_elevation(idx, step_s, location)
    night = top < SUN_NIGHT_ELEVATION_DEG
    lit = {c: night & (df[c].to_numpy(dtype=float) > SUN_NIGHT_IRRADIANCE_W_M2) for c in cols}
    failing = [c for c in cols if lit[c].any()]
    if not failing:
        return
    col = failing[0]
    i = int(np.flatnonzero(lit[col])[0])
    also = "".join(f"; also '{c}' at {int(lit[c].sum())} step(s)" for c in failing[1:])
    head = (
        f"{name}: column '{col}' is above {SUN_NIGHT_IRRADIANCE_W_M2:g} W/m2 at "
        f"{int(lit[col].sum())} step(s) when the sun is more than "
        f"{-SUN_NIGHT_ELEVATION_DEG:g} degrees below the horizon at the site "
        f"({lat:g} N, {lon:g} E){also}; first at {_where(df, i, lines)}: "
        f"{float(df[col].iloc[i]):g} W/m2 with the sun {-top[i]:.1f} degrees below the "
        "horizon. "
    )
    shift_h = estimate_shift_h(df[col].to_numpy(dtype=float), idx, step_s, location)
    offset_min = idx[0].utcoffset().total_seconds() / 60
    raise WeatherError(head + _explain(shift_h, offset_min, step_s, lon, df, i, lines))


def estimate_shift_h(
    values: np.ndarray, idx: pd.DatetimeIndex, step_s: int, location: Location
) -> int:
    """Whole-hour shift [h] of the timestamps that best lines irradiance up with the sun.

    A shift ``s`` means the file's times are ``s`` hours later than the moments the values
    describe: the value at ``t`` fits the sun at ``t - s``. Chosen by the Pearson
    correlation of the values with the cosine of the solar zenith (0 at night) at the steps'
    middles, over whole hours in ``[-SUN_SHIFT_SEARCH_H, SUN_SHIFT_SEARCH_H]``; ties go to
    the smaller shift.

    Parameters
    ----------
    values : numpy.ndarray
        Irradiance per step [W/m2]; NaN values are ignored.
    idx : pandas.DatetimeIndex
        Tz-aware interval starts of ``values``.
    step_s : int
        Length of a step [s].
    location : pvlib.location.Location
        The site.

    Returns
    -------
    int
        The shift [h]; 0 if no shift lines up better than none (or nothing varies).
    """
    ok = np.isfinite(values)
    v = values[ok]
    mid_s = (idx - idx[0]).total_seconds().to_numpy()[ok] + step_s / 2
    if v.size < 2 or np.ptp(v) == 0:
        return 0
    span_s = 3600 * SUN_SHIFT_SEARCH_H
    grid_s = np.arange(-span_s, mid_s.max() + span_s + _GRID_S, _GRID_S)
    grid = idx[0] + pd.to_timedelta(grid_s, unit="s")
    zenith = location.get_solarposition(grid)["zenith"].to_numpy()
    cos_z = np.clip(np.cos(np.radians(zenith)), 0.0, None)
    best, best_r = 0, -math.inf
    for h in sorted(range(-SUN_SHIFT_SEARCH_H, SUN_SHIFT_SEARCH_H + 1), key=abs):
        sun = np.interp(mid_s - 3600 * h, grid_s, cos_z)
        if np.ptp(sun) == 0:
            continue
        r = float(np.corrcoef(v, sun)[0, 1])
        if r > best_r:
            best, best_r = h, r
    return best


def _highest_elevation(idx: pd.DatetimeIndex, step_s: int, location: Location) -> np.ndarray:
    """The sun's highest elevation in each step [deg], taken at its start, middle and end
    (inside a step it peaks at most once, at solar noon, and steps are short next to a day)."""
    half = pd.Timedelta(seconds=step_s / 2)
    uniform = bool(((idx[1:] - idx[:-1]) == 2 * half).all())
    if uniform:  # steps share their ends: one sun position per half step
        times = pd.date_range(idx[0], periods=2 * len(idx) + 1, freq=half)
        e = location.get_solarposition(times)["elevation"].to_numpy()
        return np.maximum(np.maximum(e[0:-1:2], e[1::2]), e[2::2])
    times = idx.append([idx + half, idx + 2 * half])
    return location.get_solarposition(times)["elevation"].to_numpy().reshape(3, -1).max(axis=0)


def _coordinate(value: object, what: str, limit: float, direction: str, name: str) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, Real)
        or not math.isfinite(float(value))
        or abs(float(value)) > limit
    ):
        raise WeatherError(
            f"{name}: {what} must be a finite number in [{-limit:g}, {limit:g}] degrees "
            f"{direction}, got {value!r}; give the site's {what.split('_')[0]} (or None to skip "
            "the solar check)."
        )
    return float(value)


def _where(df: pd.DataFrame, i: int, lines: pd.Series | None) -> str:
    t = df.index[i]
    if lines is None:
        return t.isoformat()
    pos = int(lines.index.get_indexer([t])[0])
    if pos < 0:
        added = "past the file's end, holding its last row" if _held(df, t) else (
            "a row added by fill_gaps")
        return f"{t.isoformat()} ({added})"
    return f"line {int(lines.iloc[pos])} ({t.isoformat()})"


def _held(df: pd.DataFrame, t: pd.Timestamp) -> bool:
    """Whether the row at ``t`` is one read_weather holds past the end of a year file."""
    held_from = df.attrs.get("held_from")
    return bool(held_from) and t >= pd.Timestamp(held_from)


def _explain(
    shift_h: int,
    offset_min: float,
    step_s: int,
    lon: float,
    df: pd.DataFrame,
    i: int,
    lines: pd.Series | None,
) -> str:
    """What the shift says about the timestamps, and what to do."""
    if shift_h == 0:
        filled = lines is not None and int(lines.index.get_indexer([df.index[i]])[0]) < 0
        if filled and _held(df, df.index[i]):
            return (
                "That row is past the file's end and holds the file's last row, which has "
                "daylight: add the rows missing at the end of the year to the file."
            )
        if filled:
            return (
                "That row was filled by fill_gaps, which interpolates irradiance straight "
                "across the night: fill that gap in the file instead (0 W/m2 at night)."
            )
        return (
            "The irradiance lines up with the sun as the timestamps stand, so these look like "
            "bad values rather than shifted times: check those rows and the site's latitude "
            "and longitude, and fix or remove the values."
        )
    shift_min = 60 * shift_h
    here, right = fmt_offset(offset_min), fmt_offset(offset_min + shift_min)
    if offset_min != 0 and shift_min == -offset_min:
        question = "is the file in UTC written as local time?"
    elif offset_min == 0:
        question = f"is the file in local time (UTC{right}) labelled as UTC?"
    elif abs(shift_h) == 1:
        question = (
            "is daylight-saving time mixed up with standard time?"
            if shift_h < 0 or step_s != 3600
            else "is daylight-saving time mixed up with standard time, or do the timestamps "
            "mark the ends of the hourly intervals rather than their starts?"
        )
    elif shift_min == -2 * offset_min:
        question = "does the UTC offset have the wrong sign?"
    else:
        question = "is the UTC offset of the timestamps wrong (converted twice, or guessed)?"
    if lon != 0 and abs(shift_h - 2 * lon / 15) <= 1:
        question = (
            f"{question[:-1]}, or does the site's longitude have the wrong sign (degrees "
            "east: negative west of Greenwich)?"
        )
    sooner = "earlier" if shift_h > 0 else "later"
    move = f"moving every time by {-shift_h:+d} h"
    # the offset that would fit is only worth naming if it exists (UTC-12:00 .. UTC+14:00)
    fix = (
        f"write the UTC offset {right} instead of {here} on every timestamp (the same as {move})"
        if -12 * 60 <= offset_min + shift_min <= 14 * 60
        else f"correct the timestamps by {move}"
    )
    return (
        f"The timestamps look shifted by {shift_h:+d} h (the irradiance lines up best with "
        f"the sun {abs(shift_h)} h {sooner}): {question} If so, {fix}; if the weather is for "
        "another place, set the site's latitude and longitude to it."
    )
