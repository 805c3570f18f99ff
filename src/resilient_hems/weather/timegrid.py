"""The weather's time grid: its step, resampling to the simulation step (the time-weighted
mean of each new step, so energy is kept) and the rows of a simulated period, padded past
the end of the data by a documented rule."""

from __future__ import annotations

import datetime as dt
import math
import warnings

import numpy as np
import pandas as pd

from resilient_hems.weather.common import WeatherError, fmt_step, source_name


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
    diffs = step_diffs_s(df.index, source_name(df))
    values, counts = np.unique(diffs, return_counts=True)
    return int(values[counts == counts.max()].min())


def resample_weather(df: pd.DataFrame, step_s: int) -> pd.DataFrame:
    """Resample a uniform weather table to another uniform step by the time-weighted mean of
    each new step.

    Each source row is the value over its interval ``[t, t + source step)`` (NSRDB and the
    bundled files mark interval starts), and each new step ``[t, t + step_s)`` takes the
    time-weighted mean of the source intervals it overlaps, so the energy of every kept step
    (e.g. GHI times the step) is the source's exactly. Computed on the common grid of
    ``g = gcd(source step, step_s)``: the source held over each g, then the mean of each
    block of ``step_s / g``. A new step whose length divides the source step is therefore
    a plain repeat of its source value (the bundled 10-min Irma file is NSRDB's 30-min data
    repeated so), and the 15-min bundled year gives 10-min steps alternating "the value" and
    "the mean of two neighbours". The new steps start at the first timestamp; a trailing
    step that would reach past the source's end is dropped. A :class:`WeatherResampled`
    warning says so: from which step to which, and how.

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
        If ``step_s`` is not a positive integer, the data are not uniform, or the data are
        shorter than one new step.
    """
    name = source_name(df)
    if int(step_s) != step_s or step_s <= 0:
        raise WeatherError(
            f"{name}: step_s must be a positive whole number of seconds, got {step_s}."
        )
    step_s = int(step_s)
    src = uniform_step(df, name)
    if step_s == src:
        return df.copy()
    g = math.gcd(src, step_s)
    fine = _hold(df, src, g) if g < src else df
    k = step_s // g
    n = len(fine) // k
    if n == 0:
        raise WeatherError(
            f"{name}: the data span {len(df) * src} s, shorter than one step of "
            f"{fmt_step(step_s)}; cannot average to that step."
        )
    vals = fine.to_numpy(dtype=float)[: n * k].reshape(n, k, -1).mean(axis=1)
    new = pd.DatetimeIndex(df.index[0] + pd.to_timedelta(np.arange(n) * step_s, unit="s"))
    out = pd.DataFrame(vals, index=new, columns=df.columns)
    out.index.name = "time"
    out.attrs = dict(df.attrs)
    if src % step_s == 0:
        how = f"each value repeated over {src // step_s} steps"
    elif step_s % src == 0:
        how = f"each step the mean of {step_s // src} rows"
    else:
        how = f"the rows held over {fmt_step(g)}, then averaged {k} at a time"
    out.attrs["resampled"] = (f"from {fmt_step(src)} to {fmt_step(step_s)} by the "
                              f"time-weighted mean of each step ({how})")
    warnings.warn(f"{name}: the weather was resampled {out.attrs['resampled']}",
                  WeatherResampled, stacklevel=2)
    return out


class WeatherResampled(UserWarning):
    """Weather on another step than the simulation's was resampled to it."""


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

    A period that reaches past the end of the data is padded, with a
    :class:`WeatherPadding` warning: a step after the data's end repeats the data one year
    earlier if they span at least 365 days (a year study starting in late December wraps
    into the same year's January), else the data's last day. Padding covers at most that
    period (one year, or one day) past the end; beyond it the period is refused. Steps that
    use the rows a file a little short of a whole year holds past its end (see
    ``validation.YEAR_END_HOLD_MAX_S``) are named by a :class:`WeatherPadding` warning too.
    The index keeps the period's own times; ``attrs["padded"]`` says what was padded.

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
    name = source_name(df)
    if int(n_steps) != n_steps or n_steps <= 0:
        raise WeatherError(f"{name}: n_steps must be a positive whole number, got {n_steps}.")
    n_steps = int(n_steps)
    data_step = infer_step_s(df)
    if data_step != step_s:
        raise WeatherError(
            f"{name}: the weather step is {fmt_step(data_step)} but the simulation step is "
            f"{fmt_step(step_s)}; resample it to the simulation step first "
            "(build_exogenous does) or change the simulation step."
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
            f"{name}: start {t0.isoformat()} is not on the data's {fmt_step(step_s)} grid "
            f"(nearest grid times {below.isoformat()} and {(below + td).isoformat()}); "
            "choose a start on the grid."
        )
    needed = pd.DatetimeIndex(t0 + pd.to_timedelta(np.arange(n_steps) * step_s, unit="s"))
    source_times, n_padded, rule = _padded(needed, idx, step_s)
    if n_padded:
        warnings.warn(
            f"{name}: the data end at {(idx[-1] + td).isoformat()}; the last {n_padded} "
            f"step(s) of the period (to {(t0 + n_steps * td).isoformat()}) repeat {rule}",
            WeatherPadding, stacklevel=2)
    held = _held(df, source_times, td)
    n_held = int(held.sum())
    if n_held:
        warnings.warn(
            f"{name}: {n_held} step(s) of the period, from {needed[held][0].isoformat()}, use "
            f"rows past the file's end: {df.attrs['held']}", WeatherPadding, stacklevel=2)
    have = source_times.isin(idx)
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
            f"{name}: the period needs {n_steps} step(s) of {fmt_step(step_s)} from "
            f"{t0.isoformat()} to {(t0 + n_steps * td).isoformat()}, but the data cover "
            f"{idx[0].isoformat()} to {(idx[-1] + td).isoformat()} ({len(idx)} rows); "
            f"{int((~have).sum())} step(s) missing ({', '.join(detail)}). Choose a period "
            "inside the data (it may reach one day past the end of data shorter than a year, "
            "one year past a year's), or use a longer weather file (e.g. the bundled year "
            "file)."
        )
    out = df.loc[source_times].copy()
    out.index = needed
    out.attrs = dict(df.attrs)
    padded = [f"{n_padded} step(s) at the end repeat {rule}"] if n_padded else []
    if n_held:
        padded.append(f"{n_held} step(s) use rows past the file's end: {df.attrs['held']}")
    if padded:
        out.attrs["padded"] = "; ".join(padded)
    return out


def _held(df: pd.DataFrame, source_times: pd.DatetimeIndex, td: pd.Timedelta) -> np.ndarray:
    """Which steps (data times ``source_times``, each lasting ``td``) reach into the rows held
    past the end of a file a little short of a whole year (``validation._hold_year_end``)."""
    held_from = df.attrs.get("held_from")
    if not held_from:
        return np.zeros(len(source_times), dtype=bool)
    return np.asarray(source_times + td > pd.Timestamp(held_from))


class WeatherPadding(UserWarning):
    """A period reaches past the end of the weather data and was padded."""


YEAR = pd.Timedelta(days=365)


def _padded(needed: pd.DatetimeIndex, idx: pd.DatetimeIndex, step_s: int
            ) -> tuple[pd.DatetimeIndex, int, str]:
    """The data times that supply ``needed`` (see :func:`select_period`), how many of them
    are padded, and the rule; a period reaching more than one padding period past the end
    is not padded at all (so its steps are reported missing)."""
    end = idx[-1]
    span = end + pd.Timedelta(seconds=step_s) - idx[0]
    period, rule = ((YEAR, "the data one year earlier") if span >= YEAR
                    else (pd.Timedelta(days=1), "the data's last day"))
    late = needed > end
    if not late.any() or needed[-1] > end + period:
        return needed, 0, ""
    times = needed.copy().to_series(index=range(len(needed)))
    times[late] = needed[late] - period
    return pd.DatetimeIndex(times), int(late.sum()), rule


def step_diffs_s(idx: pd.Index, name: str) -> np.ndarray:
    if not isinstance(idx, pd.DatetimeIndex):
        raise WeatherError(
            f"{name}: the weather table needs a DatetimeIndex, got {type(idx).__name__}."
        )
    if len(idx) < 2:
        raise WeatherError(
            f"{name}: {len(idx)} row(s); at least 2 are needed to know the time step."
        )
    return np.round((idx[1:] - idx[:-1]).total_seconds().to_numpy()).astype(np.int64)


def uniform_step(df: pd.DataFrame, name: str) -> int:
    diffs = step_diffs_s(df.index, name)
    step = infer_step_s(df)
    bad = np.flatnonzero(diffs != step)
    if bad.size:
        i = bad[0]
        raise WeatherError(
            f"{name}: the time step is not uniform: {fmt_step(step)} expected but "
            f"{fmt_step(int(diffs[i]))} after {df.index[i].isoformat()} ({bad.size} place(s)); "
            "read the file with fill_gaps=True (CLI: --fill) first."
        )
    return step
