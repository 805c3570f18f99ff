"""The one interface every forecaster implements: ``forecast(now, observation)``.

A forecaster says, at the start of a step, what PV, house temperature and secondary demand
the coming horizon holds (index 0 = the step starting ``now``). The loop calls it once a
step; the supervisor repairs what is missing, so a forecaster may return NaN or fewer steps
than the horizon, but never values it does not believe.
"""

from __future__ import annotations

from typing import Protocol

import pandas as pd

from resilient_hems.messages import Forecast, Observation


class Forecaster(Protocol):
    """Anything that predicts the exogenous inputs of the coming horizon."""

    def forecast(self, now: pd.Timestamp, observation: Observation) -> Forecast: ...
