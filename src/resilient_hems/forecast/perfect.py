"""The perfect forecast: the exogenous truth itself over the horizon (the paper's setting,
section IV: the MPC knows the week's weather)."""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from resilient_hems.exogenous import Exogenous
from resilient_hems.messages import Forecast, Observation


@dataclass(frozen=True)
class PerfectForecaster:
    """``horizon`` steps of the truth from ``now`` on (fewer where the series end)."""

    exo: Exogenous
    horizon: int

    def forecast(self, now: pd.Timestamp, observation: Observation) -> Forecast:
        k = observation.k if self.exo.times[observation.k] == now else int(
            self.exo.times.get_loc(now))
        window = slice(k, k + self.horizon)
        e = self.exo
        return Forecast(pv_wh=e.pv_wh[window], t_house_c=e.t_house_c[window],
                        secondary_wh=e.secondary_wh[window],
                        pv_clearsky_wh=e.pv_clearsky_wh[window], time=now)
