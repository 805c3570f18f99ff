"""The supervisor between the measurements and any controller: it never lets a controller
command from garbage.

* Measurements that are missing (NaN), out of physical range or older than
  ``max_age_s`` are *invalid*; an invalid one is replaced by a model-based estimate
  (the last good state propagated through the fridge and battery models under the
  commands actually sent) for at most ``max_estimate_steps`` steps. After that the house
  gets the hardware-safe default: the compressor on a fixed duty cycle, secondary loads off,
  the battery charging from any PV surplus.
* Forecast values that are missing are repaired by persistence (the last valid value
  before them, else the first after) and a forecast shorter than the horizon is padded
  with the same hour of the day before. PV forecasts above the clear-sky bound are cut to
  it, and when the PV measured over the last step disagrees grossly with what the forecast
  said (by more than ``forecast_tolerance_wh``), the next ``correction_steps`` of the PV
  forecast are replaced by the measured value (persistence, within the clear-sky bound).
  Each repair is counted in the decision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from resilient_hems.config import SupervisorConfig
from resilient_hems.control.base import Controller
from resilient_hems.control.mpc.problem import ControllerModel, HorizonInputs, simulate_model
from resilient_hems.messages import (
    Command,
    Decision,
    DecisionSource,
    Forecast,
    Observation,
    SolveStatus,
)

T_FR_RANGE_C = (-30.0, 60.0)  # what a fridge thermometer can plausibly read [degC]
E_BAT_MARGIN = 1.05  # a battery reading up to 5 % above capacity is still plausible


def repair_series(values: np.ndarray, n: int, period: int) -> tuple[np.ndarray, int]:
    """Fill NaN by persistence and pad to ``n`` with the value one ``period`` earlier.

    Returns the repaired array and how many values were filled or padded.
    """
    x = np.asarray(values, dtype=float)[:n].copy()
    bad = ~np.isfinite(x)
    repaired = int(bad.sum())
    if bad.all():
        x[:] = 0.0
    elif repaired:
        idx = np.where(~bad, np.arange(len(x)), -1)
        np.maximum.accumulate(idx, out=idx)
        first_good = int(np.argmax(~bad))
        idx[idx < 0] = first_good
        x = x[idx]
    if len(x) < n:
        pad = n - len(x)
        out = np.concatenate([x, np.empty(pad)])
        for i in range(len(x), n):
            out[i] = out[i - period] if i >= period else out[len(x) - 1]
        x, repaired = out, repaired + pad
    return x, repaired


@dataclass
class Supervisor:
    """Wraps a controller: validates measurements and forecasts before it decides."""

    inner: Controller
    model: ControllerModel
    horizon: int
    steps_per_day: int
    limits: SupervisorConfig = field(default_factory=SupervisorConfig)
    name: str = ""
    _state: tuple[float, float] | None = None  # last good or estimated (T_fr, E_bat)
    _estimated_steps: int = 0
    _correction_left: int = 0
    _pv_measured: float = 0.0
    _last: tuple[Command, float, float, float] | None = None  # command, pv, T_house, E_s

    def __post_init__(self) -> None:
        self.name = self.name or self.inner.name

    def _valid(self, value: float, bounds: tuple[float, float], age_s: float) -> bool:
        lo, hi = bounds
        fresh = age_s <= self.limits.max_measurement_age_s
        return math.isfinite(value) and lo <= value <= hi and fresh

    def _predicted(self) -> tuple[float, float] | None:
        """The last state pushed one step through the models under the last command."""
        if self._state is None or self._last is None:
            return None
        (t, e), (cmd, pv, t_house, secondary) = self._state, self._last
        inp = HorizonInputs(t, e, np.array([pv]), np.array([t_house]), np.array([secondary]))
        _, t1, e1, _ = simulate_model(
            self.model, inp, np.array([cmd.u_fr]), np.array([cmd.u_s]),
            np.array([cmd.rate > 1.0]),
        )
        b = self.model.battery
        return float(t1[0]), float(np.clip(e1[0], b.e_lo_wh, b.e_hi_wh))

    def decide(self, obs: Observation, forecast: Forecast) -> Decision:
        fc, n_repaired = self._repair(forecast)
        fc, n_pv = self._check_pv(obs, fc)
        n_repaired += n_pv
        predicted = self._predicted()
        t_ok = self._valid(obs.t_fr_c, T_FR_RANGE_C, obs.t_fr_age_s)
        e_range = (0.0, E_BAT_MARGIN * self.model.battery.e_hi_wh)
        e_ok = self._valid(obs.e_bat_wh, e_range, obs.e_bat_age_s)
        estimated = not (t_ok and e_ok)
        if estimated:
            self._estimated_steps += 1
            if predicted is None or self._estimated_steps > self.limits.max_estimate_steps:
                return self._safe_default(obs, fc, n_repaired)
            t = obs.t_fr_c if t_ok else predicted[0]
            e = obs.e_bat_wh if e_ok else predicted[1]
            obs = replace(obs, t_fr_c=t, e_bat_wh=e)
        else:
            self._estimated_steps = 0
        decision = self.inner.decide(obs, fc)
        self._remember(obs.t_fr_c, obs.e_bat_wh, decision.command, fc)
        return replace(decision, forecast_repaired=n_repaired, estimated_state=estimated)

    def _remember(self, t: float, e: float, cmd: Command, fc: Forecast) -> None:
        self._state = (t, e)
        self._last = (cmd, float(fc.pv_wh[0]), float(fc.t_house_c[0]), float(fc.secondary_wh[0]))

    def _safe_default(self, obs: Observation, fc: Forecast, n_repaired: int) -> Decision:
        on = int(obs.k % self.limits.safe_duty_steps == 0)
        cmd = Command(u_fr=on, u_s=0, charge=1, discharge=int(on))
        self._state, self._last = None, None
        return Decision(command=cmd, source=DecisionSource.SAFE_DEFAULT,
                        status=SolveStatus.NO_MEASUREMENT, forecast_repaired=n_repaired,
                        estimated_state=True)

    def _repair(self, forecast: Forecast) -> tuple[Forecast, int]:
        n, period = self.horizon, self.steps_per_day
        pv, a = repair_series(forecast.pv_wh, n, period)
        th, b = repair_series(forecast.t_house_c, n, period)
        sec, c = repair_series(forecast.secondary_wh, n, period)
        clear = forecast.pv_clearsky_wh
        if clear is not None:
            clear, _ = repair_series(clear, n, period)
        repaired = Forecast(pv_wh=np.clip(pv, 0.0, None), t_house_c=th,
                            secondary_wh=np.clip(sec, 0.0, None), pv_clearsky_wh=clear,
                            time=forecast.time)
        return repaired, a + b + c

    def _check_pv(self, obs: Observation, fc: Forecast) -> tuple[Forecast, int]:
        """Clear-sky bound and the measured-versus-forecast check of the PV forecast."""
        pv, n = fc.pv_wh.copy(), 0
        said = None if self._last is None else self._last[1]
        measured = obs.pv_last_wh
        if said is not None and math.isfinite(measured) and (
            abs(said - measured) > self.limits.forecast_tolerance_wh
        ):
            self._correction_left = self.limits.correction_steps
            self._pv_measured = measured
        if self._correction_left > 0:
            k = min(self._correction_left, len(pv))
            pv[:k] = self._pv_measured
            n += k
            self._correction_left -= 1
        if fc.pv_clearsky_wh is not None:
            over = pv > fc.pv_clearsky_wh
            n += int(over.sum())
            pv = np.minimum(pv, fc.pv_clearsky_wh)
        return (replace(fc, pv_wh=pv), n) if n else (fc, 0)
