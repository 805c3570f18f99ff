"""``make_estimator``: the scenario's estimator, of its ``[estimator]`` kind."""

from __future__ import annotations

from resilient_hems.config import EstimatorKind, ScenarioConfig
from resilient_hems.estimate.base import Estimator, estimator_model
from resilient_hems.estimate.kalman import KalmanEstimator
from resilient_hems.estimate.model import ModelEstimator
from resilient_hems.estimate.sensors import MissingSensors


def make_estimator(cfg: ScenarioConfig) -> Estimator:
    """A fresh estimator of the scenario's ``[estimator]`` kind, for the sensors the house
    has (``fridge_sensor``, ``battery_sensor``: ``estimate.sensors``)."""
    model, c = estimator_model(cfg), cfg.estimator
    inner: Estimator = (KalmanEstimator(model, c) if c.kind is EstimatorKind.KALMAN
                        else ModelEstimator(model, c))
    if c.fridge_sensor and c.battery_sensor:
        return inner
    return MissingSensors(inner, c.fridge_sensor, c.battery_sensor, model.battery.e_hi_wh,
                          cfg.battery.initial_energy_wh)
