"""Exogenous series of a scenario, computed once from its weather: PV energy potential,
indoor house temperature (AC off) and secondary-load demand per step.

The series cover the simulated period plus one controller horizon, so a perfect forecast
is a slice of them and the last step of the run still sees a full horizon. Weather on
another step than the simulation's is resampled to it first (the time-weighted mean of each
step, ``weather.resample_weather``), and a period that reaches past the end of the data is
padded by ``weather.select_period``'s rule, with a warning: both are recorded in
``Exogenous.weather.attrs`` ("resampled", "padded").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import pvlib

from resilient_hems.config import ScenarioConfig
from resilient_hems.models.house import indoor_temperature
from resilient_hems.models.loads import secondary_demand_w
from resilient_hems.models.pv import array_irradiance_w_m2, pv_energy_wh
from resilient_hems.weather import infer_step_s, read_weather, resample_weather, select_period


@dataclass(frozen=True)
class Exogenous:
    """Per-step inputs over ``n_steps + horizon`` steps; energies per step [Wh]."""

    times: pd.DatetimeIndex
    weather: pd.DataFrame
    pv_wh: np.ndarray
    t_house_c: np.ndarray
    secondary_wh: np.ndarray
    pv_clearsky_wh: np.ndarray  # upper bound of pv_wh under a clear sky [Wh]
    pv_clearsky_model_wh: np.ndarray  # PV under pvlib's clear sky (no margin) [Wh]
    n_steps: int  # simulated steps (the rest is the last horizon's look-ahead)


def build_exogenous(cfg: ScenarioConfig, weather: pd.DataFrame | None = None) -> Exogenous:
    """Read the scenario's weather (unless given) and derive the exogenous series."""
    sim = cfg.simulation
    if weather is None:
        weather = read_weather(cfg.weather.path or None, fill_gaps=cfg.weather.fill_gaps,
                               latitude_deg=cfg.site.latitude_deg,
                               longitude_deg=cfg.site.longitude_deg)
    step = sim.step_s
    if infer_step_s(weather) != step:
        weather = resample_weather(weather, step)
    n_total = sim.n_steps + cfg.controller.horizon_steps
    period = select_period(weather, pd.Timestamp(sim.start), n_total, step)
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
    clear = clearsky_model_pv_wh(period, cfg)
    return Exogenous(
        pv_clearsky_wh=clearsky_bound_wh(clear, step),
        pv_clearsky_model_wh=clear,
        times=period.index,
        weather=period,
        pv_wh=pv,
        t_house_c=np.asarray(t_house, dtype=float),
        secondary_wh=secondary,
        n_steps=sim.n_steps,
    )


CLEARSKY_MARGIN = 1.25
"""Measured irradiance exceeds a clear-sky model under cloud enhancement and model error;
the bound is the clear-sky PV times this margin."""

CLEARSKY_WINDOW_S = 3600
"""The bound is the largest clear-sky value within +-30 min: NSRDB values are 30-min
averages held over finer steps, so near sunrise and sunset a held value can exceed the
clear sky of the step itself several times over."""


def clearsky_model_pv_wh(weather: pd.DataFrame, cfg: ScenarioConfig) -> np.ndarray:
    """PV per step under pvlib's Ineichen clear sky at the site, with the weather's air
    temperature and wind for the module temperature [Wh]: the clear-sky forecaster's base,
    what a house without internet computes from the sun's geometry, but for the module
    temperature, which here uses the true air temperature and wind of the step (a house
    would use its own thermometer's; the module's temperature coefficient makes that about
    0.4 % of the PV per degC of difference)."""
    site, step = cfg.site, cfg.simulation.step_s
    location = pvlib.location.Location(site.latitude_deg, site.longitude_deg,
                                       altitude=site.altitude_m)
    sky = location.get_clearsky(weather.index + pd.Timedelta(seconds=step / 2))
    sky.index = weather.index
    clear = sky[["ghi", "dni", "dhi"]].assign(
        temp_air=weather["temp_air"], wind_speed=weather["wind_speed"]
    )
    irradiance = array_irradiance_w_m2(clear, cfg.pv, site)
    return pv_energy_wh(
        irradiance, clear["temp_air"].to_numpy(), clear["wind_speed"].to_numpy(), cfg.pv, step
    )


def clearsky_bound_wh(clearsky_pv_wh: np.ndarray, step_s: int) -> np.ndarray:
    """Upper bound of the PV potential per step: the clear-sky PV's largest value within
    CLEARSKY_WINDOW_S, times CLEARSKY_MARGIN [Wh]."""
    window = max(1, CLEARSKY_WINDOW_S // step_s) | 1
    widest = pd.Series(clearsky_pv_wh).rolling(window, center=True, min_periods=1).max()
    return CLEARSKY_MARGIN * widest.to_numpy()
