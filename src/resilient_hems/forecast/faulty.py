"""Forecast faults: PV scaled away from the truth, holes (NaN blocks) and forecasts cut
short (:class:`FaultyForecaster`, ``[faults]``), which the supervisor must repair; and a
forecaster that raises at chosen steps (:class:`RaisingForecaster`), which the loop must
survive (``sim.loop``). Each wraps any forecaster."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from resilient_hems.config import FaultConfig
from resilient_hems.fault_streams import FORECAST, fault_stream
from resilient_hems.forecast.base import Forecaster
from resilient_hems.messages import Forecast, Observation


@dataclass
class FaultyForecaster:
    """A forecaster whose PV is scaled and whose forecasts have holes or end early."""

    forecaster: Forecaster
    cfg: FaultConfig
    _rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        self._rng = fault_stream(self.cfg, FORECAST)

    def forecast(self, now: pd.Timestamp, observation: Observation) -> Forecast:
        fc = self.forecaster.forecast(now, observation)
        rng, c = self._rng, self.cfg
        n = len(fc)
        arrays = [fc.pv_wh * c.forecast_pv_scale, fc.t_house_c.copy(), fc.secondary_wh.copy()]
        if rng.random() < c.forecast_gap_rate:
            start = int(rng.integers(0, n))
            for a in arrays:
                a[start : start + c.forecast_gap_steps] = np.nan
        if rng.random() < c.forecast_short_rate:
            cut = int(rng.integers(1, n))
            arrays = [a[:cut] for a in arrays]
        clear = None if fc.pv_clearsky_wh is None else fc.pv_clearsky_wh[: len(arrays[0])]
        return Forecast(*arrays, pv_clearsky_wh=clear, time=fc.time)


@dataclass(frozen=True)
class RaisingForecaster:
    """``forecaster``, except that the forecast of a step starting at one of the times
    ``at`` raises ``RuntimeError(message)``: a forecaster that fails on chosen steps."""

    forecaster: Forecaster
    at: frozenset[pd.Timestamp]
    message: str = "injected forecaster failure"

    def forecast(self, now: pd.Timestamp, observation: Observation) -> Forecast:
        if now in self.at:
            raise RuntimeError(self.message)
        return self.forecaster.forecast(now, observation)
