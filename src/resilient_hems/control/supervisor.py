"""The supervisor between the state estimate and any controller: it never lets a
controller command from garbage.

* The state comes from the estimator stage (``estimate``): each variable measured (a valid
  reading, as read or filtered), propagated by the model (no valid reading), a prior or
  unseen, or open loop (the house has no such sensor: the model alone, by design, for as
  long as it lasts). A controller plans from a model-propagated state for at most
  ``max_estimate_steps`` steps. After that, or when a variable rests on no reading at all
  though the house has its sensor (the fridge's prior, an unseen battery), the house gets
  the safe default (source
  ``safe_default``) until both readings are valid again: secondary loads off, the battery
  charging from any PV surplus, and the compressor on an open-loop thermostat that keeps
  the *estimated* fridge in its band (:func:`safe_cooling`). Before any reading the fridge
  estimate is the estimator's prior (default the band's middle, within half a band of any
  fridge its own thermostat kept in band). The model cannot stay wrong for long about where
  it started: open loop the initial error decays by ``a`` (0.956 with the paper's fridge, a
  3.7-h time constant) each step, so a 2-degC error is under 0.1 degC after 12 h. An unseen
  battery is not drawn on for anything but the compressor (the priority load; if the
  battery cannot carry it the plant browns out, which harms nothing), and a battery it can
  see is checked before the compressor runs.
* Forecast values that are missing are repaired by persistence (the last valid value
  before them, else the first after) and a forecast shorter than the horizon is padded
  with the same hour of the day before. PV forecasts above the clear-sky bound are cut to
  it, and when the PV measured over the last step disagrees grossly with what the forecast
  said (by more than ``forecast_tolerance_wh``), the next ``correction_steps`` of the PV
  forecast are replaced by the measured value (persistence, within the clear-sky bound).
  Each repair is counted in the decision.
* A step whose forecast, estimate or decision failed (raised, or passed the step's
  deadline: the loop, ``sim.loop``) gets the safe default too (:meth:`Supervisor.fail_safe`,
  status ``step failed``), from what did not fail: this step's forecast, else the last one
  checked shifted to now (padded like any short one); this step's estimate, else the last
  one with the fridge one step on through the model under the compressor as served (the
  battery not seen), else the fridge's prior; without any house temperature to look ahead
  with, the compressor is on the plain dead band (the baseline's ``thermostat``). Such a
  step does not hold the safe default: the next one goes back to the controller if its
  state is fresh.
* The grid's mode switch lives here, and only here, after the checks above (so a lost
  reading gets the safe default whatever the grid does): with the grid up (``obs.grid``)
  and no outage expected within the horizon (``Forecast.grid_wh`` None or above 0 in every
  step: no storm watch yet), the house is in *normal mode* (source ``normal``): the fridge
  on the safe default's thermostat that looks a step ahead (``safe_cooling`` on the
  estimated fridge: the plain dead band, with a compressor step swinging the paper's fridge
  2.7 degC, overshot the band's floor to -1.4 degC with the energy to spare), the
  secondary circuit served whenever it is wanted, normal charging from the supply (PV and
  grid) so the battery is kept full; no controller is asked. Under a storm watch (the grid
  up, some step of the horizon without it) and with the grid down the controller decides,
  as ever: the MPC plans with the grid expected in each step added to its available
  energy (``control.mpc.controller``), so pre-charging and pre-cooling for the outage are
  the optimiser's choice over the time left. With the grid down no grid is planned for,
  whatever the forecast says. The PV checks and the robust option's derating act on the
  PV alone, never on the grid. A controller that sat out normal mode resumes with the state
  it had (the MPC solves afresh, the baseline's latch is its own).
* The always-on load (``always_on_wh``, ``[loads] always_on_w``) is reserved in the safe
  default's energy check, as in the controllers': the compressor runs only if the supply
  carries it on top of the always-on load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from resilient_hems.config import SupervisorConfig
from resilient_hems.control.base import Controller
from resilient_hems.control.baseline import thermostat
from resilient_hems.control.mpc.problem import ControllerModel
from resilient_hems.control.robust import PVErrorDerating
from resilient_hems.messages import (
    FRESH_SOURCES,
    Command,
    Decision,
    DecisionSource,
    Forecast,
    GridStatus,
    Observation,
    SolveStatus,
    StateEstimate,
    StateSource,
)
from resilient_hems.models.battery import discharge_wh
from resilient_hems.models.fridge import next_temperature_c

NAN = float("nan")

_SAFE_DEFAULT_FRIDGE = {StateSource.MEASURED: "measured", StateSource.MODEL: "model estimate",
                        StateSource.PRIOR: "prior", StateSource.OPEN_LOOP: "model (no sensor)"}
"""How the safe default's detail names where its fridge temperature came from."""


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


def normal_mode(obs: Observation, fc: Forecast) -> bool:
    """Whether the house is in normal mode: the grid up and no outage expected within the
    forecast's horizon (module docstring)."""
    return obs.grid is GridStatus.UP and (fc.grid_wh is None or bool(np.all(fc.grid_wh > 0)))


def grid_as_seen(obs: Observation | None, fc: Forecast) -> Forecast:
    """``fc`` without any grid unless the house reports the grid up now (``obs`` None: no
    report, so none): a grid reported down is not planned for, whatever was forecast."""
    if fc.grid_wh is None or (obs is not None and obs.grid is GridStatus.UP):
        return fc
    return replace(fc, grid_wh=None)


def first_grid_wh(fc: Forecast | None) -> float:
    """The grid energy a forecast expects in its first step [Wh] (0: none)."""
    return 0.0 if fc is None or fc.grid_wh is None else float(fc.grid_wh[0])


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
    """Wraps a controller: checks the state estimate and the forecast before it decides."""

    inner: Controller
    model: ControllerModel
    horizon: int
    steps_per_day: int
    limits: SupervisorConfig = field(default_factory=SupervisorConfig)
    name: str = ""
    robust: PVErrorDerating | None = None  # the MPC's robust option (control/robust.py)
    always_on_wh: float = 0.0  # the always-on AC load a step, reserved ([loads]) [Wh]
    _estimated_steps: int = 0
    # once in the safe default, stay there until both readings are valid again: an estimate
    # that has run through it (or started from the prior) is the safe default's to act on,
    # not a controller's
    _holding_safe: bool = False
    _correction_left: int = 0
    _pv_measured: float = 0.0
    # the command sent, and the PV the forecast said for its step (before any margin)
    _last: tuple[Command, float] | None = None
    # the step being decided and the command sent before it (a decision that fails its
    # step is not sent: fail_safe restores the latch)
    _step_start: tuple[pd.Timestamp | None, tuple[Command, float] | None] = (None, None)
    _scored_at: pd.Timestamp | None = None  # the step the robust option last scored
    # the last step checked: its time, its checked forecast and the state it acted on
    _seen: tuple[pd.Timestamp, Forecast | None, StateEstimate] | None = None

    def __post_init__(self) -> None:
        self.name = self.name or self.inner.name

    def decide(self, obs: Observation, forecast: Forecast, estimate: StateEstimate
               ) -> Decision:
        self._step_start = (obs.time, self._last)
        repaired, n_repaired = self._repair(grid_as_seen(obs, forecast))
        if self.robust is not None:  # the forecaster's own errors, before the PV check
            self.robust.score(obs.pv_last_wh)
            self.robust.record(repaired.pv_wh)
            self._scored_at = obs.time
        fc, n_pv = self._check_pv(obs, repaired)
        n_repaired += n_pv
        said = float(fc.pv_wh[0])  # what the forecast claims, before any margin
        # the safe default keeps the forecast as it is: a margin is for planning, and the
        # fallback's check of what can run the compressor needs the expected PV
        safe_fc = fc
        self._seen = (obs.time, safe_fc, estimate)
        if self.robust is not None:
            fc = replace(fc, pv_wh=self.robust.lower(fc.pv_wh))
        estimated = not estimate.measured
        sources = (estimate.t_fr_source, estimate.e_bat_source)
        if not all(src in FRESH_SOURCES for src in sources):
            self._estimated_steps += 1
            modelled = all(src in (*FRESH_SOURCES, StateSource.MODEL) for src in sources)
            if (self._holding_safe or self._estimated_steps > self.limits.max_estimate_steps
                    or not modelled):
                self._holding_safe = True
                return self._safe_default(safe_fc, n_repaired, estimate, said)
        else:
            self._estimated_steps, self._holding_safe = 0, False
        planned = replace(obs, t_fr_c=estimate.t_fr_c, e_bat_wh=estimate.e_bat_wh)
        decision = (self._normal(estimate, fc) if normal_mode(obs, fc)
                    else self.inner.decide(planned, fc))
        self._last = (decision.command, said)
        return replace(decision, forecast_repaired=n_repaired, estimated_state=estimated)

    def _normal(self, estimate: StateEstimate, fc: Forecast) -> Decision:
        """Normal mode's command (module docstring): the thermostat's latch is the last
        command sent, whichever mode sent it."""
        m = self.model
        was_on = 0 if self._last is None else self._last[0].u_fr
        on = safe_cooling(estimate.t_fr_c, was_on, float(fc.t_house_c[0]), m)
        cmd = Command(u_fr=on, u_s=int(fc.secondary_wh[0] > 0), charge=1, rate=1.0,
                      discharge=1)
        return Decision(command=cmd, source=DecisionSource.NORMAL)

    def fail_safe(self, now: pd.Timestamp, obs: Observation | None,
                  forecast: Forecast | None, estimate: StateEstimate | None
                  ) -> tuple[Decision, StateEstimate]:
        """The safe default of the step starting at ``now`` whose forecast, estimate or
        decision failed (module docstring), and the state it acted on. ``obs``,
        ``forecast``, ``estimate``: what the step got before the failure (None: that part
        raised or never ran). The robust option records the step's forecast as unknown,
        so its leads stay aligned."""
        when, sent_before = self._step_start
        if when == now:  # a decision made this step and not sent
            self._last = sent_before
        if self.robust is not None and self._scored_at != now:
            self.robust.score(NAN if obs is None else obs.pv_last_wh)
            self.robust.record(np.full(self.horizon, NAN))
            self._scored_at = now
        fc, n_repaired = (self._repair(grid_as_seen(obs, forecast)) if forecast is not None
                          else self._held_forecast(now))
        state = estimate if estimate is not None else self._carried_estimate(obs)
        said = NAN if fc is None else float(fc.pv_wh[0])
        decision = self._safe_default(fc, n_repaired, state, said)
        self._seen = (now, fc, state)
        return replace(decision, status=SolveStatus.STEP_FAILED), state

    def _held_forecast(self, now: pd.Timestamp) -> tuple[Forecast | None, int]:
        """The last forecast checked, shifted to start at ``now`` and repaired (None: none,
        or none reaching ``now``), and the values repaired."""
        if self._seen is None or self._seen[1] is None:
            return None, 0
        then, fc, _ = self._seen
        shift = round((now - then).total_seconds() * self.steps_per_day / 86400.0)
        if not 0 <= shift < len(fc):
            return None, 0
        clear = None if fc.pv_clearsky_wh is None else fc.pv_clearsky_wh[shift:]
        grid = None if fc.grid_wh is None else fc.grid_wh[shift:]
        return self._repair(Forecast(pv_wh=fc.pv_wh[shift:], t_house_c=fc.t_house_c[shift:],
                                     secondary_wh=fc.secondary_wh[shift:],
                                     pv_clearsky_wh=clear, time=now, grid_wh=grid))

    def _carried_estimate(self, obs: Observation | None) -> StateEstimate:
        """A state for a step without an estimate: the last one's fridge one step on
        through the model (the compressor as served, else as last sent; the house as its
        forecast said), the battery not seen; before any, the fridge's prior."""
        m = self.model
        if self._seen is None:
            half = 0.5 * (m.t_hi_c - m.t_lo_c)
            return StateEstimate(t_fr_c=m.t_lo_c + half, t_fr_sd_c=half, e_bat_wh=NAN,
                                 e_bat_sd_wh=NAN, t_fr_source=StateSource.PRIOR,
                                 e_bat_source=StateSource.UNSEEN, t_fr_steps_unread=1,
                                 e_bat_steps_unread=1)
        _, fc, last = self._seen
        served = None if obs is None else obs.served
        on = (served.fridge_on if served is not None
              else 0 if self._last is None else self._last[0].u_fr)
        t_house = NAN if fc is None else float(fc.t_house_c[0])
        t = (float(next_temperature_c(last.t_fr_c, on, t_house, m.fridge))
             if math.isfinite(t_house) else last.t_fr_c)
        return StateEstimate(t_fr_c=t, t_fr_sd_c=last.t_fr_sd_c, e_bat_wh=NAN,
                             e_bat_sd_wh=NAN, t_fr_source=StateSource.MODEL,
                             e_bat_source=StateSource.UNSEEN,
                             t_fr_steps_unread=last.t_fr_steps_unread + 1,
                             e_bat_steps_unread=last.e_bat_steps_unread + 1)

    def _safe_default(self, fc: Forecast | None, n_repaired: int, estimate: StateEstimate,
                      said_pv_wh: float) -> Decision:
        """Secondary loads off, charge from any surplus, the compressor on
        :func:`safe_cooling` of the estimated fridge (module docstring); without a
        forecast, on the plain dead band and no PV counted on."""
        m = self.model
        t = estimate.t_fr_c
        # the latch is the last command sent, whichever controller sent it
        was_on = 0 if self._last is None else self._last[0].u_fr
        t_house, pv = (NAN, 0.0) if fc is None else (float(fc.t_house_c[0]),
                                                     float(fc.pv_wh[0]))
        on = (safe_cooling(t, was_on, t_house, m) if math.isfinite(t_house)
              else thermostat(t, was_on, m.t_lo_c, m.t_hi_c))
        e_seen = estimate.e_bat_source in FRESH_SOURCES
        if on and e_seen:
            b = m.battery
            load = (m.fridge.energy_on_wh + self.always_on_wh) / m.eta_inverter
            deliverable = pv + first_grid_wh(fc) + discharge_wh(
                float("inf"), estimate.e_bat_wh, b.e_lo_wh, b.discharge_limit_wh,
                b.eta_discharge)
            # a run the plant cannot power would brown out anyway
            on = int(load <= deliverable)
        cmd = Command(u_fr=on, u_s=0, charge=1, discharge=on)
        self._last = (cmd, said_pv_wh)
        battery = ("not seen" if not e_seen else "counted (no gauge)"
                   if estimate.e_bat_source is StateSource.OPEN_LOOP else "measured")
        detail = (f"fridge {_SAFE_DEFAULT_FRIDGE[estimate.t_fr_source]} {t:.2f} degC, battery "
                  f"{battery}")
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
                            time=forecast.time, grid_wh=_grid_over(forecast.grid_wh, n))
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


def _grid_over(grid_wh: np.ndarray | None, n: int) -> np.ndarray | None:
    """The expected grid over ``n`` steps: cut, or padded with its last step (a grid
    expected up stays so, one expected gone stays gone); an unknown step (NaN) expects
    none; None stays None."""
    if grid_wh is None:
        return None
    x = np.nan_to_num(np.asarray(grid_wh, dtype=float)[:n], nan=0.0, posinf=0.0, neginf=0.0)
    if len(x) < n:
        x = np.concatenate([x, np.full(n - len(x), x[-1] if len(x) else 0.0)])
    return np.clip(x, 0.0, None)
