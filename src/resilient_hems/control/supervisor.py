"""The supervisor between the measurements and any controller: it never lets a controller
command from garbage.

* Measurements that are missing (NaN), out of physical range or older than
  ``max_age_s`` are *invalid*; an invalid one is replaced by a model-based estimate
  (the last good state propagated through the fridge and battery models under the
  commands actually sent) for at most ``max_estimate_steps`` steps. After that, or when
  there is no state to propagate, the house gets the safe default (source
  ``safe_default``) until both readings are valid again: secondary loads off, the battery
  charging from any PV surplus, and the compressor on an open-loop thermostat that keeps
  the *modelled* fridge in its band (:func:`safe_cooling`). Its temperature is the reading
  where that is valid, else the fridge model propagated from the last state the supervisor
  had (reading or estimate) under the commands actually sent and the forecast house
  temperature; before any reading it starts from ``t_fr_prior_c`` (default the band's
  middle, within half a band of any fridge its own thermostat kept in band). The model
  cannot stay wrong for long about where it started: open loop the initial error decays by
  ``a`` (0.956 with the paper's fridge, a 3.7-h time constant) each step, so a 2-degC
  error is under 0.1 degC after 12 h. The battery is never estimated for the safe default:
  a battery it cannot see is not drawn on for anything but the compressor (the priority
  load; if the battery cannot carry it the plant browns out, which harms nothing), and a
  battery it can see is checked before the compressor runs, so that the estimate does not
  count a run the plant could not power.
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
from resilient_hems.models.battery import discharge_wh
from resilient_hems.models.fridge import next_temperature_c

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


def safe_cooling(t_fr_c: float, was_on: int, t_house_c: float, model: ControllerModel) -> int:
    """The safe default's compressor: a dead-band thermostat that looks one step ahead
    through the fridge model. Off when the fridge is at or below the band's lower limit or
    one cooling step would take it below; on when one step without cooling would take it
    above the upper limit; otherwise as it was (so it cycles through the whole band, which
    tolerates a model error either way better than hugging one limit).

    The lower limit wins when both would be crossed (a band narrower than one step's
    swing), as in the MPC, for which ``t_lo`` is hard and ``t_hi`` is penalised.
    """
    fr = model.fridge
    if t_fr_c <= model.t_lo_c or next_temperature_c(t_fr_c, 1, t_house_c, fr) < model.t_lo_c:
        return 0
    if next_temperature_c(t_fr_c, 0, t_house_c, fr) > model.t_hi_c:
        return 1
    return was_on


@dataclass
class Supervisor:
    """Wraps a controller: validates measurements and forecasts before it decides."""

    inner: Controller
    model: ControllerModel
    horizon: int
    steps_per_day: int
    limits: SupervisorConfig = field(default_factory=SupervisorConfig)
    name: str = ""
    t_fr_prior_c: float | None = None  # the fridge before any reading; None: band middle
    # last good or estimated (T_fr, E_bat) a decision used; E_bat NaN: not seen
    _state: tuple[float, float] | None = None
    _estimated_steps: int = 0
    # once in the safe default, stay there until both readings are valid again: an estimate
    # that has run through it (or started from the prior) is the safe default's to act on,
    # not a controller's
    _holding_safe: bool = False
    _correction_left: int = 0
    _pv_measured: float = 0.0
    _last: tuple[Command, float, float, float] | None = None  # command, pv, T_house, E_s

    def __post_init__(self) -> None:
        self.name = self.name or self.inner.name

    @property
    def state_estimate(self) -> tuple[float, float] | None:
        """(T_fr, E_bat) the last decision was made from: the readings where they were
        valid, the model's estimates where not (E_bat NaN: the battery was not seen)."""
        return self._state

    def _valid(self, value: float, bounds: tuple[float, float], age_s: float) -> bool:
        lo, hi = bounds
        fresh = age_s <= self.limits.max_measurement_age_s
        return math.isfinite(value) and lo <= value <= hi and fresh

    def _predicted(self) -> tuple[float, float] | None:
        """The last state pushed one step through the models under the last command."""
        if self._state is None or self._last is None:
            return None
        (t, e), (cmd, pv, t_house, secondary) = self._state, self._last
        if not math.isfinite(e):  # the safe default did not see the battery: fridge only
            return float(next_temperature_c(t, cmd.u_fr, t_house, self.model.fridge)), e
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
            nan = float("nan")
            t = obs.t_fr_c if t_ok else nan if predicted is None else predicted[0]
            e = obs.e_bat_wh if e_ok else nan if predicted is None else predicted[1]
            # NaN: nothing to propagate (no state yet, or a battery the safe default did not
            # see), so there is no estimate to hand a controller
            if (self._holding_safe or self._estimated_steps > self.limits.max_estimate_steps
                    or not (math.isfinite(t) and math.isfinite(e))):
                return self._safe_default(obs, fc, n_repaired, t_ok, e_ok, predicted)
            obs = replace(obs, t_fr_c=t, e_bat_wh=e)
        else:
            self._estimated_steps, self._holding_safe = 0, False
        decision = self.inner.decide(obs, fc)
        self._remember(obs.t_fr_c, obs.e_bat_wh, decision.command, fc)
        return replace(decision, forecast_repaired=n_repaired, estimated_state=estimated)

    def _remember(self, t: float, e: float, cmd: Command, fc: Forecast) -> None:
        self._state = (t, e)
        self._last = (cmd, float(fc.pv_wh[0]), float(fc.t_house_c[0]), float(fc.secondary_wh[0]))

    def _safe_default(self, obs: Observation, fc: Forecast, n_repaired: int, t_ok: bool,
                      e_ok: bool, predicted: tuple[float, float] | None) -> Decision:
        """Secondary loads off, charge from any surplus, the compressor on
        :func:`safe_cooling` of the reading or else the model's estimate (module docstring);
        the estimate goes on being propagated under the commands sent."""
        m = self.model
        self._holding_safe = True
        if t_ok:
            t, t_from = obs.t_fr_c, "measured"
        elif predicted is not None:
            t, t_from = predicted[0], "model estimate"
        else:
            prior = self.t_fr_prior_c
            t = 0.5 * (m.t_lo_c + m.t_hi_c) if prior is None else prior
            t_from = "prior"
        # the latch is the last command sent, whichever controller sent it
        was_on = 0 if self._last is None else self._last[0].u_fr
        t_house, pv = float(fc.t_house_c[0]), float(fc.pv_wh[0])
        on = safe_cooling(t, was_on, t_house, m)
        e = obs.e_bat_wh if e_ok else float("nan")
        if on and e_ok:
            b = m.battery
            load = m.fridge.energy_on_wh / m.eta_inverter
            deliverable = pv + discharge_wh(float("inf"), e, b.e_lo_wh, b.discharge_limit_wh,
                                            b.eta_discharge)
            # a run the plant cannot power would brown out anyway, and assuming it ran would
            # make the estimate colder than the fridge
            on = int(load <= deliverable)
        cmd = Command(u_fr=on, u_s=0, charge=1, discharge=on)
        self._remember(t, e, cmd, fc)
        detail = (f"fridge {t_from} {t:.2f} degC, battery "
                  f"{'measured' if e_ok else 'not seen'}")
        return Decision(command=cmd, source=DecisionSource.SAFE_DEFAULT,
                        status=SolveStatus.NO_MEASUREMENT, status_detail=detail,
                        forecast_repaired=n_repaired, estimated_state=True)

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
