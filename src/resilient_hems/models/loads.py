"""Secondary loads on daily schedules (paper section IV-A: lights 18-24 h, fans 21-09 h)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from resilient_hems.config import LoadConfig


def schedule_active(hour_of_day: np.ndarray, start_hour: float, end_hour: float) -> np.ndarray:
    """Whether a load is wanted at each clock hour; a window with end < start wraps midnight."""
    h = np.asarray(hour_of_day, dtype=float)
    if start_hour < end_hour:
        return (h >= start_hour) & (h < end_hour)
    return (h >= start_hour) | (h < end_hour)


def secondary_demand_w(times: pd.DatetimeIndex, loads: Sequence[LoadConfig]) -> np.ndarray:
    """Total secondary power wanted at the start of each step, by local clock time [W]."""
    hours = np.asarray(times.hour + times.minute / 60.0 + times.second / 3600.0, dtype=float)
    total = np.zeros(len(times))
    for load in loads:
        total += schedule_active(hours, load.start_hour, load.end_hour) * load.count * load.power_w
    return total
