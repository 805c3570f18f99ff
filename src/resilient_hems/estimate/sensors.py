"""A house without a fridge thermometer or a battery gauge: :class:`MissingSensors` wraps
any estimator so that it runs on what such a house has.

* No fridge thermometer: every fridge reading is missing, so the estimator runs the fridge
  model on the compressor's served on/off history from the prior (the band's middle). The
  model cannot stay wrong for long about where it started (the error decays by the
  fridge's ``a`` each step), but it never sees what it does not model: door openings, a
  wrong house temperature.
* No battery gauge: coulomb counting. The estimator integrates the served charge and
  discharge through the efficiencies; the anchor is the battery full, as the charge
  controller reports it (what it shows as "float"): at the first step (a battery the grid
  kept full until the outage) and after every step that ended full. The anchor is fed to
  the estimator as a reading of the capacity, so the Kalman filter's variance restarts
  there and grows with the counting in between; a drifting meter
  (``[faults] flow_meter_error_pct``) shows in the error between anchors.

Sources: what rests on the model alone because the house has no sensor is ``OPEN_LOOP``
(the supervisor lets a controller plan from it for as long as it lasts, there being no
reading to wait for); an anchor is ``MEASURED``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from resilient_hems.estimate.base import Estimator
from resilient_hems.messages import Forecast, Observation, StateEstimate, StateSource

_BY_DESIGN = (StateSource.MODEL, StateSource.PRIOR)
"""Sources that, for a variable without a sensor, mean the model by design."""


@dataclass
class MissingSensors:
    """``inner`` as a house without the fridge's (``fridge_sensor`` False) or the battery's
    (``battery_sensor`` False) sensor runs it; ``full_wh``: the battery's upper limit."""

    inner: Estimator
    fridge_sensor: bool
    battery_sensor: bool
    full_wh: float
    _started: bool = False

    def estimate(self, obs: Observation, forecast: Forecast) -> StateEstimate:
        nan = float("nan")
        if not self.fridge_sensor:
            obs = replace(obs, t_fr_c=nan, t_fr_age_s=0.0)
        if not self.battery_sensor:
            full = not self._started or (obs.served is not None and obs.served.battery_full)
            obs = replace(obs, e_bat_wh=self.full_wh if full else nan, e_bat_age_s=0.0)
        self._started = True
        est = self.inner.estimate(obs, forecast)
        if not self.fridge_sensor and est.t_fr_source in _BY_DESIGN:
            est = replace(est, t_fr_source=StateSource.OPEN_LOOP)
        if not self.battery_sensor and est.e_bat_source in _BY_DESIGN:
            est = replace(est, e_bat_source=StateSource.OPEN_LOOP)
        return est
