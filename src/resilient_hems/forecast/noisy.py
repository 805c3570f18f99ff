"""The noisy forecast: the PV truth with a seeded multiplicative error that grows with lead
time, and cloud events the forecast misses; a stand-in for a weather-service forecast of
known skill.

The error belongs to the target step, not to the forecast: one latent Gaussian series over
the run's steps, drawn once, so successive forecasts of the same step agree with each other
and come closer to the truth as the step comes near, as a real forecast revised each step
does.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.signal import lfilter

from resilient_hems.config import ForecastConfig
from resilient_hems.exogenous import Exogenous
from resilient_hems.forecast.persistence import horizon_window, window_steps
from resilient_hems.messages import Forecast, Observation

DAY_S = 86400


def relative_rmse(pv_error_pct: float, lead_s: np.ndarray | float) -> np.ndarray:
    """RMSE of the PV forecast over the RMS of the truth at lead ``lead_s`` [-]:
    ``pv_error_pct`` at 24 h, growing as the square root of the lead (a random walk's
    spread: the weather forgets at a steady rate), before and past 24 h alike."""
    return pv_error_pct / 100 * np.sqrt(np.asarray(lead_s, dtype=float) / DAY_S)


def log_variance(rel_rmse: np.ndarray) -> np.ndarray:
    """Variance ``s**2`` of the log of a mean-one lognormal factor whose relative RMSE is
    ``rel_rmse``: ``exp(s**2) - 1 = rel_rmse**2``."""
    return np.log1p(np.square(rel_rmse))


def ar1_series(rng: np.random.Generator, n: int, rho: float) -> np.ndarray:
    """``n`` steps of a stationary unit-variance Gaussian AR(1) with lag-one correlation
    ``rho``: ``z[0] ~ N(0, 1)``, ``z[i] = rho z[i-1] + sqrt(1 - rho**2) e[i]``."""
    innovations = rng.standard_normal(n)
    innovations[1:] *= np.sqrt(1.0 - rho * rho)
    return lfilter([1.0], [1.0, -rho], innovations)


def cloud_event_steps(rng: np.random.Generator, n: int, events_per_day: float,
                      event_steps: int, step_s: int) -> np.ndarray:
    """Steps (of ``n``) inside an unforeseen cloud event: events start as a Poisson process
    of ``events_per_day`` and last ``event_steps``. Starts are drawn from ``event_steps - 1``
    steps before the series on, so an event may reach into its first step and every step
    is covered with the same probability, ``1 - exp(-rate * event_steps * step_s / day)``."""
    first = -(event_steps - 1)
    places = n - first
    count = rng.poisson(events_per_day * places * step_s / DAY_S)
    inside = np.zeros(n, dtype=bool)
    for start in rng.integers(first, n, size=count):
        inside[max(0, start):start + event_steps] = True
    return inside


def missed_dip_wh(truth_wh: np.ndarray, clear_wh: np.ndarray, depth: float) -> np.ndarray:
    """What a forecast that missed a dip of ``depth`` said: the truth before the dip,
    ``truth / (1 - depth)``, at most the clear-sky PV and never below the truth."""
    lifted = truth_wh / (1.0 - depth) if depth < 1.0 else np.full_like(truth_wh, np.inf)
    return np.maximum(truth_wh, np.minimum(lifted, clear_wh))


@dataclass(frozen=True)
class NoisyForecaster:
    """PV: the truth times ``(1 + bias_pct/100) * exp(s z - s**2/2)``, where ``z`` is the
    target step's value of a unit-variance AR(1) series (correlation
    ``exp(-step_s / (3600 correlation_h))`` between neighbouring steps) and ``s**2 = ln(1 + r**2)``
    with ``r = relative_rmse(pv_error_pct, L)`` at the step's lead ``L = (j + 1) step_s``
    (the step ending at ``now + L``): the factor has mean one, so the forecast is unbiased
    but for ``bias_pct``, never negative, and its RMSE at 24 h lead is ``pv_error_pct`` of
    the truth's RMS. Inside an unforeseen cloud event the truth the error applies to is the
    truth without the dip (``missed_dip_wh``).

    ``z`` is drawn first from ``np.random.default_rng(cfg.seed)``, then the events, so cloud
    events do not change the error elsewhere. With no error, no bias and no events the
    forecast is the truth bit for bit.

    Indoor temperature and secondary demand: the truth (the error studied is the PV's).
    ``pv_clearsky_wh``: the clear-sky bound, passed through (the supervisor cuts the
    forecast to it).
    """

    exo: Exogenous
    horizon: int
    step_s: int
    cfg: ForecastConfig = field(default_factory=ForecastConfig)
    _believed_wh: np.ndarray = field(init=False, repr=False, compare=False)
    _z: np.ndarray = field(init=False, repr=False, compare=False)
    _log_var: np.ndarray = field(init=False, repr=False, compare=False)  # per horizon step

    def __post_init__(self) -> None:
        c, e, n = self.cfg, self.exo, len(self.exo.times)
        rng = np.random.default_rng(c.seed)
        z = ar1_series(rng, n, float(np.exp(-self.step_s / (c.correlation_h * 3600))))
        events = cloud_event_steps(rng, n, c.cloud_events_per_day,
                                   window_steps(c.cloud_event_h, self.step_s), self.step_s)
        believed = e.pv_wh.copy()
        believed[events] = missed_dip_wh(e.pv_wh[events], e.pv_clearsky_model_wh[events],
                                         c.cloud_event_depth)
        lead_s = (np.arange(self.horizon) + 1.0) * self.step_s
        object.__setattr__(self, "_believed_wh", believed)
        object.__setattr__(self, "_z", z)
        object.__setattr__(self, "_log_var", log_variance(relative_rmse(c.pv_error_pct, lead_s)))

    def forecast(self, now: pd.Timestamp, observation: Observation) -> Forecast:
        e = self.exo
        k, n = horizon_window(e, now, self.horizon)
        window = slice(k, k + n)
        s2 = self._log_var[:n]
        factor = (1.0 + self.cfg.bias_pct / 100) * np.exp(np.sqrt(s2) * self._z[window] - s2 / 2)
        return Forecast(pv_wh=self._believed_wh[window] * factor, t_house_c=e.t_house_c[window],
                        secondary_wh=e.secondary_wh[window],
                        pv_clearsky_wh=e.pv_clearsky_wh[window], time=now)
