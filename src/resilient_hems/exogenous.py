"""Exogenous series of a scenario, computed once from its weather: PV energy potential,
indoor house temperature (AC off) and secondary-load demand per step.

The series cover the simulated period plus one controller horizon, so a perfect forecast
is a slice of them and the last step of the run still sees a full horizon.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from resilient_hems.config import ScenarioConfig
from resilient_hems.models.house import indoor_temperature
from resilient_hems.models.loads import secondary_demand_w
from resilient_hems.models.pv import array_irradiance_w_m2, pv_energy_wh
from resilient_hems.weather import read_weather, select_period


@dataclass(frozen=True)
class Exogenous:
    """Per-step inputs over ``n_steps + horizon`` steps; energies per step [Wh]."""

    times: pd.DatetimeIndex
    weather: pd.DataFrame
    pv_wh: np.ndarray
    t_house_c: np.ndarray
    secondary_wh: np.ndarray
    n_steps: int  # simulated steps (the rest is the last horizon's look-ahead)


def build_exogenous(cfg: ScenarioConfig, weather: pd.DataFrame | None = None) -> Exogenous:
    """Read the scenario's weather (unless given) and derive the exogenous series."""
    sim = cfg.simulation
    if weather is None:
        weather = read_weather(cfg.weather.path or None, fill_gaps=cfg.weather.fill_gaps)
    n_total = sim.n_steps + cfg.controller.horizon_steps
    period = select_period(weather, pd.Timestamp(sim.start), n_total, sim.step_s)
    step = sim.step_s
    irradiance = array_irradiance_w_m2(period, cfg.pv, cfg.site)
    pv = pv_energy_wh(
        irradiance,
        period["temp_air"].to_numpy(dtype=float),
        period["wind_speed"].to_numpy(dtype=float),
        cfg.pv,
        step,
    )
    t_house = indoor_temperature(
        period, cfg.house, cfg.site.latitude_deg, cfg.site.longitude_deg, step
    )
    secondary = secondary_demand_w(period.index, cfg.loads.secondary) * step / 3600.0
    return Exogenous(
        times=period.index,
        weather=period,
        pv_wh=pv,
        t_house_c=np.asarray(t_house, dtype=float),
        secondary_wh=secondary,
        n_steps=sim.n_steps,
    )
