"""The one interface every state estimator implements, ``estimate(observation,
forecast)``, what counts as a valid reading, and :func:`make_estimator`, which builds the
scenario's.

An estimator sees each step's observation (the readings, their ages, and what the plant
served over the step before: ``Observation.served``) and the forecast made at that step
(its house temperature for the coming step is what the fridge model needs to predict the
next one). Its models are the scenario's physical ones (``[fridge]``, ``[battery]``), not
a controller variant's planning model: the paper's lossless planning model is a choice of
what to plan with, not a belief about the house.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from resilient_hems.config import ScenarioConfig
from resilient_hems.messages import Forecast, Observation, Served, StateEstimate, StateSource
from resilient_hems.models.battery import BatteryParams, battery_params, next_energy_wh
from resilient_hems.models.doors import door_disturbance_sd_c
from resilient_hems.models.fridge import FridgeDynamics, fridge_dynamics, next_temperature_c

T_FR_RANGE_C = (-30.0, 60.0)  # what a fridge thermometer can plausibly read [degC]
E_BAT_MARGIN = 1.05  # a battery reading up to 5 % above capacity is still plausible

NAN = float("nan")

State = tuple[float, float, StateSource, int]
"""One estimated variable: mean, variance, source, steps since its last valid reading."""


class Estimator(Protocol):
    """Anything that turns an observation into the state a controller plans from."""

    def estimate(self, obs: Observation, forecast: Forecast) -> StateEstimate: ...


@dataclass(frozen=True)
class EstimatorModel:
    """What an estimator knows of the house: the fridge's and the battery's models over one
    step, the fridge's band (its middle is the prior before any reading), what makes a
    reading valid, and the sensors' noise [degC, Wh] (sd; 0: exact)."""

    fridge: FridgeDynamics
    battery: BatteryParams
    t_lo_c: float
    t_hi_c: float
    max_age_s: float
    fridge_sensor_sd_c: float
    battery_sensor_sd_wh: float
    prior_t_fr_c: float | None = None  # None: the band's middle
    # the family's door openings as the fridge model's error per step: the root mean square
    # of the heat they add in a daytime step [degC] (``door_disturbance_sd_c``)
    door_sd_c: float = 0.0

    @property
    def prior_c(self) -> float:
        """The fridge before any reading: a fridge its own thermostat kept in band is within
        half a band of the middle."""
        return 0.5 * (self.t_lo_c + self.t_hi_c) if self.prior_t_fr_c is None else (
            self.prior_t_fr_c)

    def fridge_process_var_c2(self, process_sd_c: float) -> float:
        """The fridge model's error variance per step [degC^2]: ``[estimator]``'s process
        noise and the family's door openings (``models.doors``)."""
        return process_sd_c ** 2 + self.door_sd_c ** 2

    def predict_fridge(self, last: State | None, served: Served | None, t_house_c: float,
                       process_sd_c: float) -> tuple[float, float, int] | None:
        """``last`` one step on through the fridge model with the compressor as served and
        the house at ``t_house_c``: mean, variance (``a^2 P + Q``), steps unread; None when
        there is nothing to predict with (no state, nothing served, no house temperature)."""
        if last is None or served is None or not math.isfinite(t_house_c):
            return None
        mean, var, _, unread = last
        mean = float(next_temperature_c(mean, served.fridge_on, t_house_c, self.fridge))
        return mean, self.fridge.a ** 2 * var + self.fridge_process_var_c2(process_sd_c), unread

    def predict_battery(self, last: State | None, served: Served | None,
                        process_sd_wh: float) -> tuple[float, float, int] | None:
        """``last`` one step on through the energy balance with the served flows: mean,
        variance (``P + Q``), steps unread; None without a state seen or what was served."""
        if last is None or served is None or not math.isfinite(last[0]):
            return None
        mean, var, _, unread = last
        b = self.battery
        mean = next_energy_wh(mean, served.charge_wh, served.discharge_wh, b.eta_charge,
                              b.eta_discharge)
        return mean, var + process_sd_wh ** 2, unread

    def fridge_prior(self, last: State | None) -> State:
        """The fridge on its prior: the band's middle (or ``prior_t_fr_c``), sd half the
        band."""
        half = 0.5 * (self.t_hi_c - self.t_lo_c)
        return self.prior_c, half * half, StateSource.PRIOR, _unread(last) + 1

    def t_fr_valid(self, obs: Observation) -> bool:
        return _valid(obs.t_fr_c, T_FR_RANGE_C, obs.t_fr_age_s, self.max_age_s)

    def e_bat_valid(self, obs: Observation) -> bool:
        bounds = (0.0, E_BAT_MARGIN * self.battery.e_hi_wh)
        return _valid(obs.e_bat_wh, bounds, obs.e_bat_age_s, self.max_age_s)


def house_temperature_for_step(forecast: Forecast, last_c: float) -> float:
    """The house temperature a forecast gives for its first step, else ``last_c`` (a hole
    in the forecast does not make the fridge's prediction unknown)."""
    if len(forecast.t_house_c) and math.isfinite(forecast.t_house_c[0]):
        return float(forecast.t_house_c[0])
    return last_c


def battery_unseen(last: State | None) -> State:
    """A battery not seen: NaN, one more step unread."""
    return NAN, NAN, StateSource.UNSEEN, _unread(last) + 1


def _unread(last: State | None) -> int:
    return 0 if last is None else last[3]


def state_estimate(t: State, e: State, e_mean_wh: float | None = None) -> StateEstimate:
    """The estimate of the fridge's ``t`` and the battery's ``e`` (its mean reported as
    ``e_mean_wh`` where given)."""
    return StateEstimate(t_fr_c=t[0], t_fr_sd_c=math.sqrt(t[1]),
                         e_bat_wh=e[0] if e_mean_wh is None else e_mean_wh,
                         e_bat_sd_wh=math.sqrt(e[1]), t_fr_source=t[2], e_bat_source=e[2],
                         t_fr_steps_unread=t[3], e_bat_steps_unread=e[3])


def _valid(value: float, bounds: tuple[float, float], age_s: float, max_age_s: float) -> bool:
    """Missing (NaN), out of physical range or older than ``max_age_s``: not valid."""
    lo, hi = bounds
    return math.isfinite(value) and lo <= value <= hi and age_s <= max_age_s


def estimator_model(cfg: ScenarioConfig, prior_t_fr_c: float | None = None) -> EstimatorModel:
    """The estimator's view of a scenario's house."""
    step = cfg.simulation.step_s
    return EstimatorModel(
        fridge=fridge_dynamics(cfg.fridge, step),
        battery=battery_params(cfg.battery, step),
        t_lo_c=cfg.fridge.t_low_c,
        t_hi_c=cfg.fridge.t_high_c,
        max_age_s=cfg.supervisor.max_measurement_age_s,
        fridge_sensor_sd_c=cfg.faults.sensor_noise_c,
        battery_sensor_sd_wh=cfg.faults.sensor_noise_wh,
        prior_t_fr_c=prior_t_fr_c,
        door_sd_c=door_disturbance_sd_c(cfg),
    )

