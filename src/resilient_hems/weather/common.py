"""What every part of weather input shares: its error, its required columns and how its
messages name files, steps and missing rows."""

from __future__ import annotations

import pandas as pd

REQUIRED_COLUMNS: tuple[str, ...] = ("ghi", "dni", "temp_air", "wind_speed")
"""Columns every weather table must have: GHI and DNI [W/m2], air temperature [degC],
wind speed [m/s]."""


IRRADIANCE_COLUMNS: tuple[str, ...] = ("ghi", "dni", "dhi")
"""Irradiance columns [W/m2] that are checked (units, night) and clipped when present."""


COLUMN_UNITS: dict[str, str] = {
    "ghi": "W/m2", "dni": "W/m2", "dhi": "W/m2", "temp_air": "degC", "wind_speed": "m/s"
}
"""Units of the columns the simulation reads, for messages that say what to write."""


class WeatherError(ValueError):
    """Weather data that cannot be used as they are.

    The message names the problem, where it is (file, column, first offending timestamp or
    line, how many rows) and what to do about it.
    """


FILL_HINT = "pass fill_gaps=True (CLI: --fill) to interpolate gaps and NaN values in time"


def source_name(df: pd.DataFrame) -> str:
    return str(df.attrs.get("source", "weather data"))


def missing_rows(first: pd.Timestamp, k: int, td: pd.Timedelta) -> str:
    if k == 1:
        return f"1 missing row at {first.isoformat()}"
    return f"{k} missing rows from {first.isoformat()} to {(first + (k - 1) * td).isoformat()}"


def fmt_offset(minutes: float) -> str:
    """A UTC offset in minutes as ISO 8601 text, e.g. ``-300`` -> ``"-05:00"``."""
    sign = "-" if minutes < 0 else "+"
    m = round(abs(minutes))
    return f"{sign}{m // 60:02d}:{m % 60:02d}"


def fmt_step(step_s: int) -> str:
    if step_s % 3600 == 0:
        return f"{step_s} s ({step_s // 3600} h)"
    if step_s % 60 == 0:
        return f"{step_s} s ({step_s // 60} min)"
    return f"{step_s} s"
