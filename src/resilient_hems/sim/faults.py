"""Sensor faults: missing, frozen and noisy readings, and flow meters that drift; and a
forecaster that fails.
:class:`FaultySensors` wraps a plant, so the plant runs on the truth and only what the
controller reads is corrupted; :class:`FailingForecaster` wraps a forecaster, which then
raises at seeded steps (``[faults] forecaster_failure_rate``). The loop has no fault code:
it gives a step whose part raised the supervisor's safe default (``sim.loop``). Forecast
values' faults: ``forecast.faulty``, solver faults: ``control.mpc.faulty``, random
streams: ``fault_streams``; the fridge's door openings are the plant's own disturbance.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd

from resilient_hems.config import FaultConfig
from resilient_hems.fault_streams import DOOR, SENSOR_NOISE, SENSOR_STALE, fault_stream
from resilient_hems.forecast.base import Forecaster
from resilient_hems.messages import Ack, Command, Forecast, Observation
from resilient_hems.sim.plant import Plant

FORECASTER_FAILURE = DOOR + 1
"""The random stream of the forecaster's failures: the family after ``fault_streams``'
last, as its rule for a new one says (the streams before it stay as they were). It belongs
in ``fault_streams`` with the others; it is here while that module is another change's."""

FORECASTER_FAILURE_MESSAGE = "injected forecaster failure ([faults] forecaster_failure_rate)"


@dataclass
class FaultySensors:
    """A plant whose readings are noisy, frozen or missing; what it does is untouched.
    A frozen spell lasts ``stale_steps`` steps of ``step_s`` seconds from the observation
    it froze at, counted by the observations' times."""

    plant: Plant
    cfg: FaultConfig
    step_s: float
    _noise: np.random.Generator = field(init=False)
    _stale_rng: np.random.Generator = field(init=False)
    # per sensor: the value it froze at, when it froze and when it thaws
    _frozen: dict[str, tuple[float, pd.Timestamp, pd.Timestamp]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._noise = fault_stream(self.cfg, SENSOR_NOISE)
        self._stale_rng = fault_stream(self.cfg, SENSOR_STALE)

    def observe(self, now: pd.Timestamp) -> Observation:
        obs = self.plant.observe(now)
        rng, c = self._noise, self.cfg
        t, e = obs.t_fr_c, obs.e_bat_wh
        if c.sensor_noise_c:
            t += rng.normal(0.0, c.sensor_noise_c)
        if c.sensor_noise_wh:
            e += rng.normal(0.0, c.sensor_noise_wh)
        now = obs.time
        (t, t_age), (e, e_age) = self._stale("t_fr", t, now), self._stale("e_bat", e, now)
        if rng.random() < c.sensor_dropout_rate:
            t = float("nan")
        if rng.random() < c.sensor_dropout_rate:
            e = float("nan")
        served = obs.served
        if served is not None and c.flow_meter_error_pct:
            drift = c.flow_meter_error_pct / 100.0
            served = replace(served, charge_wh=served.charge_wh * (1.0 + drift),
                             discharge_wh=served.discharge_wh * (1.0 - drift))
        return replace(obs, t_fr_c=t, e_bat_wh=e, t_fr_age_s=t_age, e_bat_age_s=e_age,
                       served=served)

    def apply(self, command: Command, now: pd.Timestamp) -> Ack:
        return self.plant.apply(command, now)

    def snapshot(self) -> dict[str, Any]:
        """The faults' state, as JSON data: the random streams' positions and the frozen
        readings, for a house that is restarted to go on reading as it would have
        (:meth:`restore`)."""
        return {"noise": self._noise.bit_generator.state,
                "stale": self._stale_rng.bit_generator.state,
                "frozen": {name: [float(value), since.isoformat(), until.isoformat()]
                           for name, (value, since, until) in self._frozen.items()}}

    def restore(self, saved: dict[str, Any]) -> None:
        """Go on from a :meth:`snapshot` (a KeyError or ValueError for one that is not)."""
        self._noise.bit_generator.state = saved["noise"]
        self._stale_rng.bit_generator.state = saved["stale"]
        self._frozen = {name: (float(value), pd.Timestamp(since), pd.Timestamp(until))
                        for name, (value, since, until) in saved["frozen"].items()}

    def _stale(self, name: str, value: float, now: pd.Timestamp) -> tuple[float, float]:
        """A frozen sensor repeats the reading it froze at; its age grows [s]."""
        if name in self._frozen:
            frozen_value, since, until = self._frozen[name]
            if now < until:
                return frozen_value, (now - since).total_seconds()
            del self._frozen[name]
        if self._stale_rng.random() < self.cfg.sensor_stale_rate:
            spell = pd.Timedelta(seconds=self.cfg.stale_steps * self.step_s)
            self._frozen[name] = (value, now, now + spell)
        return value, 0.0


def forecaster_failures(cfg: FaultConfig, times: pd.DatetimeIndex) -> frozenset[pd.Timestamp]:
    """The steps of ``times`` (a scenario's, from its start) at which the forecaster fails:
    each with probability ``forecaster_failure_rate``, one draw per step of ``times`` from
    the stream of its own (``seed``). So the steps are a function of the scenario alone:
    the same in a simulation and in the live service (a restarted one's too, and whatever
    steps it missed), and other faults do not move them."""
    stream = np.random.SeedSequence(cfg.seed).spawn(FORECASTER_FAILURE + 1)[FORECASTER_FAILURE]
    draws = np.random.default_rng(stream).random(len(times))
    return frozenset(times[draws < cfg.forecaster_failure_rate])


@dataclass(frozen=True)
class FailingForecaster:
    """``forecaster``, whose forecast of a step starting at one of ``at`` raises
    ``RuntimeError`` once it is made: the failure costs that step its forecast and nothing
    else (the forecaster's own state, a persistence forecaster's history say, and the
    other faults' random streams go on as in a run without it)."""

    forecaster: Forecaster
    at: frozenset[pd.Timestamp]

    def forecast(self, now: pd.Timestamp, observation: Observation) -> Forecast:
        made = self.forecaster.forecast(now, observation)
        if now in self.at:
            raise RuntimeError(FORECASTER_FAILURE_MESSAGE)
        return made


def failing_forecaster(forecaster: Forecaster, cfg: FaultConfig,
                       times: pd.DatetimeIndex) -> Forecaster:
    """``forecaster``, failing at :func:`forecaster_failures` of ``times`` when
    ``forecaster_failure_rate`` is above 0; else ``forecaster`` itself."""
    if cfg.forecaster_failure_rate <= 0:
        return forecaster
    return FailingForecaster(forecaster, forecaster_failures(cfg, times))
