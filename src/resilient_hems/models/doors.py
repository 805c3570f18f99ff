"""The family's fridge door openings (``[faults] door_openings_per_day``): a seeded
disturbance of the plant that the controllers' models do not know, and its statistics,
which an estimator may (the house's habits, not their realisation).

An opening is a pulse of ``door_opening_heat_j / C_fr`` on the fridge's temperature at
the end of its step (it lasts seconds, a step minutes); openings come as a Poisson process
at ``door_openings_per_day`` spread over DOOR_HOURS, from the faults' seed (their own
stream, ``fault_streams.DOOR``).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from resilient_hems.config import ScenarioConfig
from resilient_hems.fault_streams import DOOR, fault_stream

DOOR_HOURS = (7.0, 22.0)
"""When the family opens the fridge (local clock) [h]."""


def openings_per_step(cfg: ScenarioConfig) -> float:
    """The Poisson rate of openings in a step within DOOR_HOURS [1/step]."""
    hours = DOOR_HOURS[1] - DOOR_HOURS[0]
    return cfg.faults.door_openings_per_day * cfg.simulation.step_s / 3600.0 / hours


def pulse_c(cfg: ScenarioConfig) -> float:
    """What one opening adds to the fridge's temperature [degC]."""
    return cfg.faults.door_opening_heat_j / cfg.fridge.capacitance_j_per_c


def door_openings_c(cfg: ScenarioConfig, times: pd.DatetimeIndex) -> np.ndarray:
    """The temperature each step's door openings add to the fridge at its end [degC]."""
    gain = np.zeros(len(times))
    if cfg.faults.door_openings_per_day <= 0:
        return gain
    hours = np.asarray(times.hour + times.minute / 60.0, dtype=float)
    awake = (hours >= DOOR_HOURS[0]) & (hours < DOOR_HOURS[1])
    openings = fault_stream(cfg.faults, DOOR).poisson(openings_per_step(cfg), len(times))
    return openings * awake * pulse_c(cfg)


def door_disturbance_sd_c(cfg: ScenarioConfig) -> float:
    """The root mean square of what the openings add in one daytime step [degC]: a Poisson
    number at rate ``lam`` of pulses ``dT`` has the second moment ``lam (1 + lam) dT^2``
    (its variance plus its mean squared: a model that leaves the openings out errs by the
    whole of it). The daytime rate, the larger, so that an estimator tuned with it does
    not trust its model more than it should."""
    lam = openings_per_step(cfg)
    return math.sqrt(lam * (1.0 + lam)) * pulse_c(cfg)
