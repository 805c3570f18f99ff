"""The clear-sky forecast: pvlib's clear sky at the site (the sun's geometry, no internet)
times the clear-sky index the house's PV meter measured over the last hours."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from resilient_hems.config import ForecastConfig
from resilient_hems.exogenous import Exogenous
from resilient_hems.forecast.persistence import (
    clearsky_index,
    hold_last,
    horizon_window,
    indexed_clearsky_wh,
    persisted_t_house_c,
    window_steps,
)
from resilient_hems.messages import Forecast, Observation


@dataclass(frozen=True)
class ClearSkyForecaster:
    """PV: the clear-sky model PV of the horizon times the clear-sky index of the last
    ``cfg.clearsky_index_h`` hours of measured PV, clipped to [0, CLEARSKY_INDEX_MAX] (the
    index estimated last where none can be now, at night or before any measurement; 1 before
    any). The index is one number for the whole horizon: today's cloudiness persists.

    Indoor temperature: yesterday's reading at the same time of day, else the reading now
    held, as the persistence forecast (a house-model forecast from forecast weather is later
    work). Secondary demand: the occupants' schedule, known ahead. ``pv_clearsky_wh``: the
    clear-sky bound, passed through.
    """

    exo: Exogenous
    horizon: int
    step_s: int
    cfg: ForecastConfig = field(default_factory=ForecastConfig)
    _held: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        window = window_steps(self.cfg.clearsky_index_h, self.step_s)
        index = clearsky_index(self.exo.pv_wh, self.exo.pv_clearsky_model_wh, window)
        object.__setattr__(self, "_held", hold_last(index))

    def forecast(self, now: pd.Timestamp, observation: Observation) -> Forecast:
        e = self.exo
        k, n = horizon_window(e, now, self.horizon)
        window = slice(k, k + n)
        return Forecast(
            pv_wh=indexed_clearsky_wh(e.pv_clearsky_model_wh, self._held, k, n),
            t_house_c=persisted_t_house_c(e.t_house_c, k, n, 86400 // self.step_s),
            secondary_wh=e.secondary_wh[window], pv_clearsky_wh=e.pv_clearsky_wh[window],
            time=now,
        )
