"""A house without a fridge thermometer or a battery gauge: :class:`MissingSensors` wraps
any estimator so that it runs on what such a house has.

* No fridge thermometer: every fridge reading is missing, so the estimator runs the fridge
  model on the compressor's served on/off history from the prior (the band's middle). The
  model cannot stay wrong for long about where it started (the error decays by the
  fridge's ``a`` each step), but it never sees what it does not model: door openings, a
  wrong house temperature.
* No battery gauge: coulomb counting. The estimator integrates the served charge and
  discharge through the efficiencies. It starts from the scenario's stated charge
  (``[battery] initial_energy_wh``: what the installer or the user says, the battery the
  grid kept full until the outage by default) and is re-anchored whenever the charge
  controller reports the battery full (what it shows as "float"). Each anchor is fed to the
  estimator as a reading, so the Kalman filter's variance restarts there and grows with the
  counting in between; a drifting meter (``[faults] flow_meter_error_pct``) shows in the
  error between anchors. Only a full battery is a measurement (source MEASURED); a start
  below full is a statement, OPEN_LOOP.

Sources: what rests on the model alone because the house has no sensor is ``OPEN_LOOP``,
the fridge's prior (the band's middle) at the first step included: the supervisor lets a
controller plan from it for as long as it lasts, there being no reading to wait for. Its
error stays bounded for the fridge (the model forgets its start by ``a`` a step: the
variance tends to ``Q / (1 - a^2)``) but not for the count, which only a full battery
resets.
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
    (``battery_sensor`` False) sensor runs it; ``full_wh``: the battery's upper limit,
    ``start_wh``: the stated charge at the first step."""

    inner: Estimator
    fridge_sensor: bool
    battery_sensor: bool
    full_wh: float
    start_wh: float
    _started: bool = False

    def estimate(self, obs: Observation, forecast: Forecast) -> StateEstimate:
        nan = float("nan")
        if not self.fridge_sensor:
            obs = replace(obs, t_fr_c=nan, t_fr_age_s=0.0)
        stated = False
        if not self.battery_sensor:
            full = obs.served is not None and obs.served.battery_full
            stated = not self._started and self.start_wh < self.full_wh
            anchor = self.full_wh if full else self.start_wh if not self._started else nan
            obs = replace(obs, e_bat_wh=anchor, e_bat_age_s=0.0)
        self._started = True
        est = self.inner.estimate(obs, forecast)
        if not self.fridge_sensor and est.t_fr_source in _BY_DESIGN:
            est = replace(est, t_fr_source=StateSource.OPEN_LOOP)
        if not self.battery_sensor and (est.e_bat_source in _BY_DESIGN or stated):
            est = replace(est, e_bat_source=StateSource.OPEN_LOOP)
        return est
