"""The persistence forecast: the house's own measurements of the day before (or of the last
hour) taken as the coming horizon's, and the measured-history helpers it shares with the
clear-sky forecast (the clear-sky index, yesterday's indoor temperature).

What a house can know at the start of step ``k``: the PV its meter saw over the steps
before ``k`` (``exo.pv_wh[:k]``), its thermometer's indoor temperature up to and including
step ``k`` (``exo.t_house_c[:k + 1]``), the clear sky from the sun's geometry at any time
(``exo.pv_clearsky_model_wh``) and the occupants' schedule at any time
(``exo.secondary_wh`` is that schedule, so it is read for the horizon as it stands). Nothing
here reads ``exo.pv_wh[k:]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from resilient_hems.config import ForecastConfig
from resilient_hems.exogenous import Exogenous
from resilient_hems.messages import Forecast, Observation

MIN_CLEARSKY_WH_PER_STEP = 1.0
"""Below this mean clear-sky PV per step over the index's window [Wh] (night, dawn, or no
measurement yet) the measured-to-clear ratio is noise over almost nothing: no index."""

CLEARSKY_INDEX_MAX = 1.2
"""Largest clear-sky index believed [-]: cloud enhancement and the NSRDB's 30-min values
held over 10-min steps push measured PV above the clear-sky model (past 1.2 only for a few
steps near sunrise and sunset, where the clear sky is small), and a forecast built on such a
ratio would promise more than a clear day gives all horizon long."""

SCALE_RATIO_MAX = 3.0
"""Largest factor ``yesterday_scaled`` applies to yesterday's PV [-]: a ratio of two indexes
each estimated from a couple of hours can be huge when yesterday's was nearly dark; past 3 it
says more about the estimate than about the weather."""


def window_steps(hours: float, step_s: int) -> int:
    """Steps in ``hours`` (at least one)."""
    return max(1, round(hours * 3600 / step_s))


def clearsky_index(pv_wh: np.ndarray, clear_wh: np.ndarray, window: int) -> np.ndarray:
    """Clear-sky index at the start of every step ``k = 0 .. len(pv_wh)``: the measured PV of
    the ``window`` steps before ``k`` (fewer at the start of the series) over the clear-sky
    model's, clipped to [0, CLEARSKY_INDEX_MAX]; NaN where the clear sky over the window
    averages less than MIN_CLEARSKY_WH_PER_STEP per step (a missing step counts as none).

    Causal: entry ``k`` is computed from ``pv_wh[:k]`` only (a running sum), so the whole
    series can be computed once and read step by step as a house would have."""
    pv = np.concatenate(([0.0], np.cumsum(pv_wh, dtype=float)))
    clear = np.concatenate(([0.0], np.cumsum(clear_wh, dtype=float)))
    lo = np.maximum(np.arange(len(pv)) - window, 0)
    pv_sum, clear_sum = pv - pv[lo], clear - clear[lo]
    ok = clear_sum >= MIN_CLEARSKY_WH_PER_STEP * window
    index = np.full(len(pv), np.nan)
    index[ok] = np.clip(pv_sum[ok] / clear_sum[ok], 0.0, CLEARSKY_INDEX_MAX)
    return index


def hold_last(values: np.ndarray, first: float = 1.0) -> np.ndarray:
    """``values`` with every NaN replaced by the last finite value before it (``first``
    before any): an index that cannot be estimated now is the one estimated last."""
    known = np.isfinite(values)
    last = np.where(known, np.arange(len(values)), -1)
    np.maximum.accumulate(last, out=last)
    return np.where(last >= 0, values[np.maximum(last, 0)], first)


def same_time_earlier(k: int, n: int, steps_per_day: int, latest: int) -> np.ndarray:
    """For each of the ``n`` steps from ``k``: the step at the same time of day, one or more
    whole days earlier, that is no later than ``latest`` (negative: before the series)."""
    steps = k + np.arange(n)
    days = np.maximum(1, -(-(steps - latest) // steps_per_day))  # ceil, at least a day
    return steps - days * steps_per_day


def persisted_t_house_c(t_house_c: np.ndarray, k: int, n: int, steps_per_day: int
                        ) -> np.ndarray:
    """Indoor temperature of the ``n`` steps from ``k``: the thermometer's reading at the
    same time of day a day before (whole days, for a horizon past a day) where the run has
    that history, else the reading now held. Reads ``t_house_c[:k + 1]`` only."""
    source = same_time_earlier(k, n, steps_per_day, latest=k)
    return np.where(source >= 0, t_house_c[np.maximum(source, 0)], t_house_c[k])


def indexed_clearsky_wh(clear_wh: np.ndarray, held_index: np.ndarray, k: int, n: int
                        ) -> np.ndarray:
    """The clear-sky forecast's PV of the ``n`` steps from ``k``: the clear-sky model times the
    index held at ``k`` (``hold_last`` of ``clearsky_index``)."""
    return clear_wh[k:k + n] * held_index[k]


def horizon_window(exo: Exogenous, now: pd.Timestamp, horizon: int) -> tuple[int, int]:
    """The step starting at ``now`` (by time: a house has no simulator index) and how many
    steps of the horizon the series still hold."""
    k = int(exo.times.get_loc(now))
    return k, min(horizon, len(exo.times) - k)


@dataclass(frozen=True)
class PersistenceForecaster:
    """PV from the house's own PV meter, by ``cfg.persistence``:

    - ``yesterday``: each step's PV as measured at the same time the day before (whole days
      back for a horizon past a day);
    - ``yesterday_scaled``: that, times today's clear-sky index over the last
      ``cfg.clearsky_index_h`` hours over the index of the same clock window the day the
      value comes from (clipped to [0, SCALE_RATIO_MAX]; 1 where either index cannot be
      estimated, e.g. at night, so the night keeps yesterday's profile as it was), capped at
      the clear-sky bound: a cloudy morning after a clear day scales yesterday down;
    - ``last_hour``: the mean measured PV of the last hour held for the whole horizon, a
      crude reference that knows nothing of the sun's course (NaN before any measurement,
      for the supervisor to repair).

    Where a step has no history (the run's first day), ``yesterday`` and ``yesterday_scaled``
    fall back to the clear-sky forecast: the clear-sky model times the clear-sky index of the
    last ``cfg.clearsky_index_h`` hours (the last one estimated where it cannot be now; 1
    before any).

    Indoor temperature: yesterday's reading at the same time of day, else the reading now
    held (a house-model forecast from forecast weather is later work). Secondary demand: the
    occupants' schedule, known ahead. ``pv_clearsky_wh``: the clear-sky bound, passed
    through.
    """

    exo: Exogenous
    horizon: int
    step_s: int
    cfg: ForecastConfig = field(default_factory=ForecastConfig)
    _index: np.ndarray = field(init=False, repr=False, compare=False)  # NaN: none now
    _held: np.ndarray = field(init=False, repr=False, compare=False)  # the last one known

    def __post_init__(self) -> None:
        window = window_steps(self.cfg.clearsky_index_h, self.step_s)
        index = clearsky_index(self.exo.pv_wh, self.exo.pv_clearsky_model_wh, window)
        object.__setattr__(self, "_index", index)
        object.__setattr__(self, "_held", hold_last(index))

    @property
    def steps_per_day(self) -> int:
        return 86400 // self.step_s

    def forecast(self, now: pd.Timestamp, observation: Observation) -> Forecast:
        e, day = self.exo, self.steps_per_day
        k, n = horizon_window(e, now, self.horizon)
        window = slice(k, k + n)
        if self.cfg.persistence == "last_hour":
            seen = e.pv_wh[max(0, k - window_steps(1.0, self.step_s)):k]
            pv = np.full(n, seen.mean() if len(seen) else np.nan)
        else:
            pv = self._yesterday_pv_wh(k, n)
        return Forecast(pv_wh=pv, t_house_c=persisted_t_house_c(e.t_house_c, k, n, day),
                        secondary_wh=e.secondary_wh[window],
                        pv_clearsky_wh=e.pv_clearsky_wh[window], time=now)

    def _yesterday_pv_wh(self, k: int, n: int) -> np.ndarray:
        e, day = self.exo, self.steps_per_day
        source = same_time_earlier(k, n, day, latest=k - 1)
        known = source >= 0
        pv = e.pv_wh[np.maximum(source, 0)]
        if self.cfg.persistence == "yesterday_scaled":
            # the index of the same clock window on the day each value comes from: as many
            # whole days before now as the value is before its step
            then = source - np.arange(n)
            then_index = np.where(then >= 0, self._index[np.maximum(then, 0)], np.nan)
            ratio = self._index[k] / np.where(then_index > 0, then_index, np.nan)
            ratio = np.where(np.isfinite(ratio), np.clip(ratio, 0.0, SCALE_RATIO_MAX), 1.0)
            pv = np.minimum(pv * ratio, e.pv_clearsky_wh[k:k + n])
        return np.where(known, pv, indexed_clearsky_wh(e.pv_clearsky_model_wh, self._held, k, n))
