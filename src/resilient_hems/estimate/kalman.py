"""The ``kalman`` estimator: two scalar Kalman filters, one on the fridge's model and one on
the battery's, each fed the step's reading when it is valid.

Fridge (state T [degC]). Predict through the fridge model with the compressor as it was
served and the house temperature the forecast gave for the step just served (the ``none``
estimator's ``base.house_temperature_for_step``): ``T = a T + b_on_c u + d T_house``,
``P = a^2 P + Q`` with ``Q = fridge_process_sd_c^2`` plus the family's door openings
second moment per step (``models.doors.door_disturbance_sd_c``: the house's habits, not
their realisation). Update with a valid reading ``z``:
``K = P / (P + R)``, ``T += K (z - T)``, ``P = (1 - K) P`` with
``R = max(sensor noise, min_fridge_sensor_sd_c)^2``.

Battery (state E [Wh]). Predict through the energy balance with the served flows:
``E = E + eta_c charge - discharge / eta_dc``, ``P = P + Q`` with
``Q = battery_process_sd_wh^2``. Update as the fridge, with
``R = max(sensor noise, min_battery_sensor_sd_wh)^2``.

Conventions shared with the ``none`` estimator (``estimate.model``), so the two are
interchangeable:

* Before any reading the fridge is the prior (the band's middle, sd half the band; source
  PRIOR) and the battery is not seen (NaN, UNSEEN). The prior is a state like any other:
  once the plant has served a step it is propagated through the model (source MODEL), and
  without a reading the two estimators give the same numbers.
* A step without a valid reading (missing, out of range, older than ``max_age_s``) is a
  prediction only: source MODEL, one more step unread.
* A prediction needs what the plant served (``Observation.served``) and, for the fridge, a
  house temperature. Without them there is nothing to predict with and the state is lost,
  as in the ``none`` estimator: the fridge falls back to the prior, the battery to not seen
  (its variance is not merely inflated by Q: unmetered flows of up to a step's charge or
  discharge limit would make such a variance a false claim).

Choices of this filter:

* The first valid reading, and any valid reading when the state is lost, initialises the
  filter at the reading itself (``x = z``, ``P = R``); the prior, and the model's propagation
  of it, is not blended in. The prior is a guess (a thermostat would have kept the fridge in
  band), not a calibrated belief: a fridge found warm after an outage would be pulled
  towards the band and reported too certain. With the filter initialised so, its first
  estimate is the ``none`` estimator's (the reading, with the sensor's noise floored).
* The reported battery mean is clipped to ``[0, e_hi]`` (an energy the battery cannot hold;
  a valid reading may be up to 5 % above capacity; the ``none`` estimator reports its
  propagated mean unclipped, so the two differ there); the filter's own state is not clipped,
  so it stays the linear Gaussian filter whose variance is its error's (a clipped state
  would be biased and the variance no longer its error's). The clip can only bring the
  mean closer to any energy the battery can hold; the standard deviation is left as is.
"""

from __future__ import annotations

import math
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


def _update(mean: float, var: float, z: float, r: float) -> tuple[float, float]:
    """The Kalman update of a scalar state (``mean``, ``var``) by a reading ``z`` of noise
    variance ``r`` > 0."""
    gain = var / (var + r)
    return mean + gain * (z - mean), (1.0 - gain) * var


@dataclass
class KalmanEstimator:
    """Readings filtered through the fridge's and the battery's models (module docstring)."""

    model: EstimatorModel
    cfg: EstimatorConfig = field(default_factory=EstimatorConfig)
    _t: State | None = None
    _e: State | None = None
    _t_house_c: float = NAN  # the forecast's house temperature for the step just served
    _t_read: bool = False  # the fridge's state rests on a reading (False: on the prior)

    @property
    def fridge_noise_var_c2(self) -> float:
        """R of the fridge's reading [degC^2]: the sensor's noise, at least the minimum."""
        return max(self.model.fridge_sensor_sd_c, self.cfg.min_fridge_sensor_sd_c) ** 2

    @property
    def battery_noise_var_wh2(self) -> float:
        """R of the battery's reading [Wh^2]: the sensor's noise, at least the minimum."""
        return max(self.model.battery_sensor_sd_wh, self.cfg.min_battery_sensor_sd_wh) ** 2

    def estimate(self, obs: Observation, forecast: Forecast) -> StateEstimate:
        t = self._fridge(obs)
        e = self._battery(obs)
        self._t, self._e = t, e
        self._t_house_c = house_temperature_for_step(forecast, self._t_house_c)
        e_mean = min(max(e[0], 0.0), self.model.battery.e_hi_wh) if math.isfinite(e[0]) else e[0]
        return state_estimate(t, e, e_mean)

    def _fridge(self, obs: Observation) -> State:
        m = self.model
        valid = m.t_fr_valid(obs)
        p = m.predict_fridge(self._t, obs.served, self._t_house_c, self.cfg.fridge_process_sd_c)
        if p is not None:
            mean, var, unread = p
            if not valid:
                return mean, var, StateSource.MODEL, unread + 1
            if self._t_read:
                return (*_update(mean, var, obs.t_fr_c, self.fridge_noise_var_c2),
                        StateSource.MEASURED, 0)
        self._t_read = valid
        if valid:
            return obs.t_fr_c, self.fridge_noise_var_c2, StateSource.MEASURED, 0
        return m.fridge_prior(self._t)

    def _battery(self, obs: Observation) -> State:
        m = self.model
        valid = m.e_bat_valid(obs)
        p = m.predict_battery(self._e, obs.served, self.cfg.battery_process_sd_wh)
        if p is not None:
            mean, var, unread = p
            if not valid:
                return mean, var, StateSource.MODEL, unread + 1
            return (*_update(mean, var, obs.e_bat_wh, self.battery_noise_var_wh2),
                    StateSource.MEASURED, 0)
        if valid:
            return obs.e_bat_wh, self.battery_noise_var_wh2, StateSource.MEASURED, 0
        return battery_unseen(self._e)
