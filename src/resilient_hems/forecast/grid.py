"""What the house expects of the grid over the horizon: the storm watch as a forecast.

:class:`GridForecaster` wraps the scenario's forecaster and adds ``Forecast.grid_wh``, the
grid energy expected in each step of the horizon, from the grid's status the house reports
now (``Observation.grid``) and what it has been told of the outage
(``exogenous.GridTimeline``):

* the grid down: None (no grid is planned for; its return is not modelled);
* up, and no warning yet: the import limit in every step (the grid is expected to stay);
* up, under a storm watch (from ``[grid] outage_start - warning_h`` on): the limit in the
  steps before the outage and 0 from it on, so a controller sees the outage coming within
  its horizon (a warning longer than the horizon acts once the outage enters it).

The PV, house and secondary forecasts are the inner forecaster's, untouched. It is the
outermost forecaster of a run (``sim.loop.run_closed_loop``), so no fault wrapper, which
rebuilds forecasts from their PV, house and secondary arrays, drops the grid. A live house
told of a storm by a message rather than a scenario gives its own timeline the same way.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd

from resilient_hems.exogenous import GridTimeline
from resilient_hems.forecast.base import Forecaster
from resilient_hems.messages import Forecast, GridStatus, Observation


class GridForecaster:
    """``inner``'s forecast with the grid expected over ``horizon`` steps of ``step_s``
    (module docstring)."""

    def __init__(self, inner: Forecaster, timeline: GridTimeline, horizon: int, step_s: int):
        self.inner, self.timeline = inner, timeline
        self._offsets = pd.to_timedelta(range(horizon), unit="s") * step_s

    def forecast(self, now: pd.Timestamp, observation: Observation) -> Forecast:
        fc = self.inner.forecast(now, observation)
        if observation.grid is not GridStatus.UP:
            return fc
        return replace(fc, grid_wh=self.expected_wh(now))

    def expected_wh(self, now: pd.Timestamp) -> np.ndarray:
        """The grid expected in each step of the horizon from ``now``, the grid up [Wh]
        (what :meth:`forecast` adds; also the service's mode, ``service.serve``)."""
        return self.timeline.expected_wh(now, now + self._offsets)


def with_grid(forecaster: Forecaster, timeline: GridTimeline, horizon: int, step_s: int
              ) -> Forecaster:
    """``forecaster`` as a run with ``timeline`` uses it: itself when the grid is down from
    the start (the paper's case: nothing to add), else behind :class:`GridForecaster`."""
    if timeline.outage_at is None:
        return forecaster
    return GridForecaster(forecaster, timeline, horizon, step_s)
