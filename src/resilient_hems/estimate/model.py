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

from dataclasses import dataclass, field

from resilient_hems.config import EstimatorConfig
from resilient_hems.estimate.base import (
    NAN,
    EstimatorModel,
    State,
    battery_unseen,
    house_temperature_for_step,
    state_estimate,
)
from resilient_hems.messages import Forecast, Observation, StateEstimate, StateSource


@dataclass
class ModelEstimator:
    """Readings as read; the models where they are missing (module docstring)."""

    model: EstimatorModel
    cfg: EstimatorConfig = field(default_factory=EstimatorConfig)
    _t: State | None = None
    _e: State | None = None
    _t_house_c: float = NAN  # the forecast's house temperature for the step just served

    def estimate(self, obs: Observation, forecast: Forecast) -> StateEstimate:
        m, served = self.model, obs.served
        if m.t_fr_valid(obs):
            t: State = (obs.t_fr_c, m.fridge_sensor_sd_c ** 2, StateSource.MEASURED, 0)
        elif (p := m.predict_fridge(self._t, served, self._t_house_c,
                                    self.cfg.fridge_process_sd_c)) is not None:
            t = (p[0], p[1], StateSource.MODEL, p[2] + 1)
        else:
            t = m.fridge_prior(self._t)
        if m.e_bat_valid(obs):
            e: State = (obs.e_bat_wh, m.battery_sensor_sd_wh ** 2, StateSource.MEASURED, 0)
        elif (p := m.predict_battery(self._e, served, self.cfg.battery_process_sd_wh)
              ) is not None:
            e = (p[0], p[1], StateSource.MODEL, p[2] + 1)
        else:
            e = battery_unseen(self._e)
        self._t, self._e = t, e
        self._t_house_c = house_temperature_for_step(forecast, self._t_house_c)
        return state_estimate(t, e)
