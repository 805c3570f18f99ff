"""The perfect forecast: the exogenous truth itself over the horizon (the paper's setting,
section IV: the MPC knows the week's weather)."""

from __future__ import annotations

from dataclasses import dataclass, field

import pandas as pd

from resilient_hems.exogenous import Exogenous
from resilient_hems.messages import Forecast, Observation


@dataclass
class PerfectForecaster:
    """``horizon`` steps of the truth from ``now`` on (fewer where the series end). It goes
    by ``now`` alone: the step after the one it last forecast is tried first (a run's next
    step), any other time is looked up."""

    exo: Exogenous
    horizon: int
    _next: int = field(default=0, init=False, repr=False, compare=False)

    def forecast(self, now: pd.Timestamp, observation: Observation) -> Forecast:
        times, k = self.exo.times, self._next
        if k >= len(times) or times[k] != now:
            k = int(times.get_loc(now))
        self._next = k + 1
        window = slice(k, k + self.horizon)
        e = self.exo
        return Forecast(pv_wh=e.pv_wh[window], t_house_c=e.t_house_c[window],
                        secondary_wh=e.secondary_wh[window],
                        pv_clearsky_wh=e.pv_clearsky_wh[window], time=now)
