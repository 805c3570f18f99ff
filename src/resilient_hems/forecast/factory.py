"""``make_forecaster``: the forecaster a scenario's ``[forecast]`` section names. Forecast
faults are not its business: the loop wraps what it gets in :class:`FaultyForecaster`.

The forecasters other than the perfect one are imported when asked for: the noisy one
needs scipy.signal, which every process that runs the loop would otherwise load (a bench
case process is measured for its memory)."""

from __future__ import annotations

from resilient_hems.config import ForecastKind, ScenarioConfig
from resilient_hems.exogenous import Exogenous
from resilient_hems.forecast.base import Forecaster
from resilient_hems.forecast.perfect import PerfectForecaster


def make_forecaster(cfg: ScenarioConfig, exo: Exogenous) -> Forecaster:
    """The forecaster of ``cfg.forecast.kind`` over ``exo``, one controller horizon long."""
    horizon, kind = cfg.controller.horizon_steps, cfg.forecast.kind
    args = (exo, horizon, cfg.simulation.step_s, cfg.forecast)
    if kind is ForecastKind.PERFECT:
        return PerfectForecaster(exo, horizon)
    if kind is ForecastKind.PERSISTENCE:
        from resilient_hems.forecast.persistence import PersistenceForecaster

        return PersistenceForecaster(*args)
    if kind is ForecastKind.CLEARSKY:
        from resilient_hems.forecast.clearsky import ClearSkyForecaster

        return ClearSkyForecaster(*args)
    if kind is ForecastKind.NOISY:
        from resilient_hems.forecast.noisy import NoisyForecaster

        return NoisyForecaster(*args)
    raise ValueError(f"unknown forecast kind {kind!r}")
