"""The persistence forecast: the house's own measurements of the day before (or of the last
hour) taken as the coming horizon's, and the measured-history helpers it shares with the
clear-sky forecast (the clear-sky index, yesterday's outdoor readings, the indoor
temperature from the house model stepped on the forecast weather).

What a house can know at the start of step ``k``: the PV its meter saw over the steps
before ``k`` (``exo.pv_wh[:k]``), its outdoor thermometer's and anemometer's readings of the
steps before ``k`` (``exo.weather``'s ``temp_air`` and ``wind_speed`` up to ``k - 1``), the
state of its house model now (``exo.house_state_c[k]``, whose indoor air temperature is its
thermometer's reading ``exo.t_house_c[k]``), the house model itself (``exo.house``), the
sun's geometry and the clear sky at any time (``exo.house_geometry``,
``exo.dni_clearsky_w_m2``, ``exo.pv_clearsky_model_wh``) and the occupants' schedule at any
time (``exo.secondary_wh`` is that schedule, so it is read for the horizon as it stands).
Nothing here reads ``exo.pv_wh[k:]``, any weather of step ``k`` or later, or the house's
state after ``k``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from resilient_hems.config import ForecastConfig
from resilient_hems.exogenous import Exogenous
from resilient_hems.messages import Forecast, Observation
from resilient_hems.models.house import IndoorResponse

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


def persisted(values: np.ndarray, k: int, n: int, steps_per_day: int, latest: int
              ) -> np.ndarray:
    """A measured series over the ``n`` steps from ``k``: the reading at the same time of day
    a day before (whole days, for a horizon past a day) where the series has it by step
    ``latest`` (the last one measured, ``0 <= latest``), else the reading of ``latest`` held.
    ``values`` is indexed by step along its first axis (a series, or several side by side).
    Reads ``values[:latest + 1]`` only."""
    if latest < 0:
        raise ValueError(f"latest ({latest}): nothing measured yet")
    source = same_time_earlier(k, n, steps_per_day, latest=latest)
    return values[np.where(source >= 0, source, latest)]


def pv_sky_index(pv_wh: np.ndarray, clear_wh: np.ndarray) -> np.ndarray:
    """Per-step clear-sky index of a PV forecast: ``pv_wh`` over the clear-sky model PV
    ``clear_wh`` of the same steps, clipped to [0, CLEARSKY_INDEX_MAX], where the clear sky
    gives at least MIN_CLEARSKY_WH_PER_STEP (a ratio over less is noise); 0 where it gives
    less (night, the first and last minutes of the day); 1 where the forecast is NaN (no
    belief: the clear sky, as the clear-sky index before any measurement)."""
    ok = clear_wh >= MIN_CLEARSKY_WH_PER_STEP
    ratio = np.clip(pv_wh / np.where(ok, clear_wh, 1.0), 0.0, CLEARSKY_INDEX_MAX)
    return np.where(ok, np.where(np.isnan(ratio), 1.0, ratio), 0.0)


@dataclass(frozen=True)
class IndoorForecast:
    """The indoor temperature of a horizon from the house model stepped on forecast weather,
    for a forecaster over ``exo`` at steps of ``step_s``.

    The model starts from the house's state now, ``exo.house_state_c[k]``: the state an
    observer would hold that ran the house model on the house's own measured weather (a
    simplification: it is the simulated house's true state, whose indoor air temperature
    the thermometer reads, ``exo.t_house_c[k]``; a real observer would estimate the wall,
    attic and internal-mass temperatures from that reading and its weather, with errors).
    Then it is stepped on the forecast weather of the horizon:

    - ambient temperature and wind: the outdoor readings at the same time of day a day
      before where the run has them (``persisted``, up to step ``k - 1``: a reading of step
      ``k`` is the weather to come), else the last reading (of step ``k - 1``) held;
    - DNI: pvlib's clear-sky DNI of the horizon's steps times the per-step clear-sky index
      of the forecaster's own PV forecast (``pv_sky_index``). That index is of global
      plane-of-array irradiance; applied to DNI it is an approximation, which under clouds
      overstates the beam (DNI falls faster than global irradiance as clouds thicken);
    - the sun's geometry of the horizon's steps, precomputed for the run
      (``exo.house_geometry``): no pvlib call per forecast.

    Element 0 is the indoor temperature now, ``exo.t_house_c[k]``. At ``k = 0`` there is no
    outdoor reading yet and that temperature is held for the horizon. The internal gains are
    the model's constant ones; secondary demand is the schedule, forecast apart.
    """

    exo: Exogenous
    step_s: int
    _response: IndoorResponse = field(init=False, repr=False, compare=False)
    _outdoor: np.ndarray = field(init=False, repr=False, compare=False)  # (n, 2): T, wind

    def __post_init__(self) -> None:
        outdoor = self.exo.weather[["temp_air", "wind_speed"]].to_numpy(dtype=float)
        object.__setattr__(self, "_response", IndoorResponse.of(self.exo.house))
        object.__setattr__(self, "_outdoor", outdoor)

    def t_house_c(self, k: int, pv_wh: np.ndarray) -> np.ndarray:
        """The indoor temperature [degC] of the ``len(pv_wh)`` steps from ``k``, whose PV
        forecast is ``pv_wh`` [Wh]."""
        e, n = self.exo, len(pv_wh)
        if k == 0:
            return np.full(n, e.t_house_c[0])
        day, window = 86400 // self.step_s, slice(k, k + n)
        index = pv_sky_index(np.asarray(pv_wh, dtype=float), e.pv_clearsky_model_wh[window])
        outdoor = persisted(self._outdoor, k, n, day, latest=k - 1)
        inputs = e.house.inputs(e.house_geometry[window], e.dni_clearsky_w_m2[window] * index,
                                outdoor[:, 0], outdoor[:, 1])
        return self._response(e.house_state_c[k], inputs)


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

    Indoor temperature: the house model stepped from its state now on yesterday's outdoor
    readings and the clear sky dimmed by this PV forecast's own clear-sky index
    (:class:`IndoorForecast`). Secondary demand: the occupants' schedule, known ahead.
    ``pv_clearsky_wh``: the clear-sky bound, passed through.
    """

    exo: Exogenous
    horizon: int
    step_s: int
    cfg: ForecastConfig = field(default_factory=ForecastConfig)
    _index: np.ndarray = field(init=False, repr=False, compare=False)  # NaN: none now
    _held: np.ndarray = field(init=False, repr=False, compare=False)  # the last one known
    _indoor: IndoorForecast = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        window = window_steps(self.cfg.clearsky_index_h, self.step_s)
        index = clearsky_index(self.exo.pv_wh, self.exo.pv_clearsky_model_wh, window)
        object.__setattr__(self, "_index", index)
        object.__setattr__(self, "_held", hold_last(index))
        object.__setattr__(self, "_indoor", IndoorForecast(self.exo, self.step_s))

    @property
    def steps_per_day(self) -> int:
        return 86400 // self.step_s

    def forecast(self, now: pd.Timestamp, observation: Observation) -> Forecast:
        e = self.exo
        k, n = horizon_window(e, now, self.horizon)
        window = slice(k, k + n)
        if self.cfg.persistence == "last_hour":
            seen = e.pv_wh[max(0, k - window_steps(1.0, self.step_s)):k]
            pv = np.full(n, seen.mean() if len(seen) else np.nan)
        else:
            pv = self._yesterday_pv_wh(k, n)
        return Forecast(pv_wh=pv, t_house_c=self._indoor.t_house_c(k, pv),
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
