"""Fault injection for the closed loop: failing solves, missing, frozen and noisy sensors,
holes in and truncation of the forecast. Every fault draws from its own random stream
(spawned from ``faults.seed``), so a run is reproducible and switching one fault on does
not change when another one strikes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from resilient_hems.config import FaultConfig
from resilient_hems.control.base import Forecast, Observation
from resilient_hems.control.mpc.controller import Solve, failed_plan
from resilient_hems.control.mpc.problem import HorizonInputs, Plan


@dataclass
class FaultInjector:
    """Corrupts what the controller sees; the plant always runs on the truth."""

    cfg: FaultConfig
    step_s: float
    _rngs: list[np.random.Generator] = field(init=False)
    _frozen: dict[str, tuple[float, int, int]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(
            self.cfg.seed).spawn(4)]

    def observe(self, obs: Observation) -> Observation:
        rng, c = self._rngs[0], self.cfg
        t, e = obs.t_fr_c, obs.e_bat_wh
        if c.sensor_noise_c:
            t += rng.normal(0.0, c.sensor_noise_c)
        if c.sensor_noise_wh:
            e += rng.normal(0.0, c.sensor_noise_wh)
        (t, t_age), (e, e_age) = self._stale("t_fr", t, obs.k), self._stale("e_bat", e, obs.k)
        if rng.random() < c.sensor_dropout_rate:
            t = float("nan")
        if rng.random() < c.sensor_dropout_rate:
            e = float("nan")
        return replace(obs, t_fr_c=t, e_bat_wh=e, t_fr_age_s=t_age, e_bat_age_s=e_age)

    def _stale(self, name: str, value: float, k: int) -> tuple[float, float]:
        """A frozen sensor repeats the reading it froze at; its age grows."""
        if name in self._frozen:
            frozen_value, since, until = self._frozen[name]
            if k < until:
                return frozen_value, (k - since) * self.step_s
            del self._frozen[name]
        if self._rngs[1].random() < self.cfg.sensor_stale_rate:
            self._frozen[name] = (value, k, k + self.cfg.stale_steps)
        return value, 0.0

    def forecast(self, fc: Forecast) -> Forecast:
        rng, c = self._rngs[2], self.cfg
        n = len(fc)
        arrays = [fc.pv_wh * c.forecast_pv_scale, fc.t_house_c.copy(), fc.secondary_wh.copy()]
        if rng.random() < c.forecast_gap_rate:
            start = int(rng.integers(0, n))
            for a in arrays:
                a[start : start + c.forecast_gap_steps] = np.nan
        if rng.random() < c.forecast_short_rate:
            cut = int(rng.integers(1, n))
            arrays = [a[:cut] for a in arrays]
        clear = None if fc.pv_clearsky_wh is None else fc.pv_clearsky_wh[: len(arrays[0])]
        return Forecast(*arrays, pv_clearsky_wh=clear)

    def failing(self, solve: Solve) -> Solve:
        """``solve`` that, at the configured rate, returns no plan (as after a time-out)."""
        rng, rate = self._rngs[3], self.cfg.solver_failure_rate

        def maybe_fail(inputs: HorizonInputs) -> Plan:
            if rng.random() < rate:
                return failed_plan(len(inputs.pv_wh), "injected_failure")
            return solve(inputs)

        return maybe_fail
