"""The ``none`` estimator: each valid reading is used as read; a missing one is replaced by
the last state propagated through the models under what the plant served.

A fridge without a valid reading is the last estimate pushed one step through the fridge
model with the compressor as it was served and the house temperature the forecast gave
for that step (before any reading: the prior, the band's middle). A battery without one is
the last estimate plus the served charge less the served discharge, through the
efficiencies (before any reading, or when the meters reported no flows: not seen, NaN). The
standard deviation is the sensor's noise for a reading, and grows by the model's error per
step (``[estimator]``'s process noise) for every step propagated; half the band for the
prior.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from resilient_hems.config import EstimatorConfig
from resilient_hems.estimate.base import EstimatorModel
from resilient_hems.messages import Forecast, Observation, StateEstimate, StateSource
from resilient_hems.models.battery import next_energy_wh
from resilient_hems.models.fridge import next_temperature_c

NAN = float("nan")


def house_temperature_for_step(forecast: Forecast, last_c: float) -> float:
    """The house temperature a forecast gives for its first step, else ``last_c`` (a hole
    in the forecast does not make the fridge's prediction unknown)."""
    if len(forecast.t_house_c) and math.isfinite(forecast.t_house_c[0]):
        return float(forecast.t_house_c[0])
    return last_c


@dataclass
class ModelEstimator:
    """Readings as read; the models where they are missing (module docstring)."""

    model: EstimatorModel
    cfg: EstimatorConfig = field(default_factory=EstimatorConfig)
    _t: tuple[float, float, StateSource, int] | None = None  # mean, variance, source, unread
    _e: tuple[float, float, StateSource, int] | None = None
    _t_house_c: float = NAN  # the forecast's house temperature for the step just served

    def estimate(self, obs: Observation, forecast: Forecast) -> StateEstimate:
        m, served = self.model, obs.served
        if m.t_fr_valid(obs):
            t = (obs.t_fr_c, m.fridge_sensor_sd_c ** 2, StateSource.MEASURED, 0)
        elif self._t is not None and served is not None and math.isfinite(self._t_house_c):
            mean, var, _, unread = self._t
            mean = float(next_temperature_c(mean, served.fridge_on, self._t_house_c, m.fridge))
            a = m.fridge.a
            t = (mean, a * a * var + m.fridge_process_var_c2(self.cfg.fridge_process_sd_c),
                 StateSource.MODEL, unread + 1)
        else:
            half = 0.5 * (m.t_hi_c - m.t_lo_c)
            unread = 0 if self._t is None else self._t[3]
            t = (m.prior_c, half * half, StateSource.PRIOR, unread + 1)
        if m.e_bat_valid(obs):
            e = (obs.e_bat_wh, m.battery_sensor_sd_wh ** 2, StateSource.MEASURED, 0)
        elif self._e is not None and served is not None and math.isfinite(self._e[0]):
            mean, var, _, unread = self._e
            b = m.battery
            mean = next_energy_wh(mean, served.charge_wh, served.discharge_wh, b.eta_charge,
                                  b.eta_discharge)
            e = (mean, var + self.cfg.battery_process_sd_wh ** 2, StateSource.MODEL, unread + 1)
        else:
            unread = 0 if self._e is None else self._e[3]
            e = (NAN, NAN, StateSource.UNSEEN, unread + 1)
        self._t, self._e = t, e
        self._t_house_c = house_temperature_for_step(forecast, self._t_house_c)
        return StateEstimate(t_fr_c=t[0], t_fr_sd_c=math.sqrt(t[1]), e_bat_wh=e[0],
                             e_bat_sd_wh=math.sqrt(e[1]), t_fr_source=t[2], e_bat_source=e[2],
                             t_fr_steps_unread=t[3], e_bat_steps_unread=e[3])
