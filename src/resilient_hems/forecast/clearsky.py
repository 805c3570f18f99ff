"""The clear-sky forecast: pvlib's clear sky at the site (the sun's geometry, no internet)
times the clear-sky index the house's PV meter measured over the last hours."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from resilient_hems.config import ForecastConfig
from resilient_hems.exogenous import Exogenous
from resilient_hems.forecast.persistence import (
    IndoorForecast,
    clearsky_index,
    hold_last,
    horizon_window,
    indexed_clearsky_wh,
    window_steps,
)
from resilient_hems.messages import Forecast, Observation


@dataclass(frozen=True)
class ClearSkyForecaster:
    """PV: the clear-sky model PV of the horizon times the clear-sky index of the last
    ``cfg.clearsky_index_h`` hours of measured PV, clipped to [0, CLEARSKY_INDEX_MAX] (the
    index estimated last where none can be now, at night or before any measurement; 1 before
    any). The index is one number for the whole horizon: today's cloudiness persists.

    Indoor temperature: the house model stepped from its state now on yesterday's outdoor
    readings and the clear sky dimmed by the same index (:class:`IndoorForecast`, as the
    persistence forecast). Secondary demand: the occupants' schedule, known ahead.
    ``pv_clearsky_wh``: the clear-sky bound, passed through.
    """

    exo: Exogenous
    horizon: int
    step_s: int
    cfg: ForecastConfig = field(default_factory=ForecastConfig)
    _held: np.ndarray = field(init=False, repr=False, compare=False)
    _indoor: IndoorForecast = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        window = window_steps(self.cfg.clearsky_index_h, self.step_s)
        index = clearsky_index(self.exo.pv_wh, self.exo.pv_clearsky_model_wh, window)
        object.__setattr__(self, "_held", hold_last(index))
        object.__setattr__(self, "_indoor", IndoorForecast(self.exo, self.step_s))

    def forecast(self, now: pd.Timestamp, observation: Observation) -> Forecast:
        e = self.exo
        k, n = horizon_window(e, now, self.horizon)
        window = slice(k, k + n)
        pv = indexed_clearsky_wh(e.pv_clearsky_model_wh, self._held, k, n)
        return Forecast(
            pv_wh=pv, t_house_c=self._indoor.t_house_c(k, pv),
            secondary_wh=e.secondary_wh[window], pv_clearsky_wh=e.pv_clearsky_wh[window],
            time=now,
        )
