"""Sensor faults: missing, frozen and noisy readings, and flow meters that drift.
:class:`FaultySensors` wraps a plant, so the plant runs on the truth and only what the
controller reads is corrupted; the loop has no fault code (forecast faults:
``forecast.faulty``, solver faults: ``control.mpc.faulty``, random streams:
``fault_streams``; the fridge's door openings are the plant's own disturbance).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from resilient_hems.config import FaultConfig
from resilient_hems.fault_streams import SENSOR_NOISE, SENSOR_STALE, fault_stream
from resilient_hems.messages import Ack, Command, Observation
from resilient_hems.sim.plant import Plant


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
