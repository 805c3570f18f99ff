"""Exogenous series of a scenario, computed once from its weather: PV energy potential,
indoor house temperature (AC off) and secondary-load demand per step, and what the offline
forecasters need besides: the house model, its state at the start of every step, the sun's
geometry of the house and pvlib's clear sky.

The series cover the simulated period plus one controller horizon, so a perfect forecast
is a slice of them and the last step of the run still sees a full horizon. Weather on
another step than the simulation's is resampled to it first (the time-weighted mean of each
step, ``weather.resample_weather``), and a period that reaches past the end of the data is
padded by ``weather.select_period``'s rule, with a warning: both are recorded in
``Exogenous.weather.attrs`` ("resampled", "padded").

:func:`exogenous_of` derives the series from the period's rows; a study's tasks, whose
windows are slices of one year, give it the parts already computed for the whole year
(``studies.scenario.shared_exogenous``), every one a step-by-step function of the step's
time and weather, so that a slice is what the window would compute (the warm-up of the
house, which depends on the window's first day, and the clear-sky bound, a rolling maximum,
are the window's own).

The grid's timeline (``[grid]``, :class:`GridTimeline`) is part of the scenario's exogenous
truth too: when the grid is up, what it can supply, and from when the house is warned of
its outage; the plant reads the first two, the storm-watch forecaster
(``forecast.grid``) the last.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import pvlib

from resilient_hems.config import ScenarioConfig
from resilient_hems.models.house import HouseGeometry, HouseModel, house_geometry, house_states
from resilient_hems.models.loads import secondary_demand_w
from resilient_hems.models.pv import array_irradiance_w_m2, pv_energy_wh
from resilient_hems.weather import infer_step_s, read_weather, resample_weather, select_period


@dataclass(frozen=True)
class GridTimeline:
    """When the grid is up and what the house knows of its outage (``config.GridConfig``).

    The grid is up in a step that starts before ``outage_at`` and down from it on (None:
    down from the start, the paper's case); while up it can supply ``import_limit_wh`` a
    step. ``watch_from``: from when the controller knows ``outage_at`` (a storm watch;
    None: it is never told, and learns of the outage when the grid goes)."""

    outage_at: pd.Timestamp | None = None
    import_limit_wh: float = 0.0
    watch_from: pd.Timestamp | None = None

    @classmethod
    def of(cls, cfg: ScenarioConfig) -> GridTimeline:
        """The timeline of a scenario's ``[grid]``."""
        g = cfg.grid
        at = g.outage_at
        if at is None:
            return cls()
        outage = pd.Timestamp(at)
        warned = outage - pd.Timedelta(hours=g.warning_h) if g.warning_h > 0 else None
        return cls(outage, import_limit_wh(cfg), warned)

    def up(self, times: pd.DatetimeIndex) -> np.ndarray:
        """Per step starting at ``times``: whether the grid is up (bool)."""
        if self.outage_at is None:
            return np.zeros(len(times), dtype=bool)
        return np.asarray(times < self.outage_at)

    def supply_wh(self, times: pd.DatetimeIndex) -> np.ndarray:
        """Per step starting at ``times``: what the grid can supply [Wh] (0 where down)."""
        return np.where(self.up(times), self.import_limit_wh, 0.0)

    def expected_wh(self, now: pd.Timestamp, times: pd.DatetimeIndex) -> np.ndarray:
        """What a house whose grid is up at ``now`` expects it to supply in the steps
        starting at ``times`` [Wh]: the limit in every step until it is warned
        (``watch_from``), then 0 in the outage's steps."""
        if self.watch_from is None or now < self.watch_from:
            return np.full(len(times), self.import_limit_wh)
        return self.supply_wh(times)


def import_limit_wh(cfg: ScenarioConfig) -> float:
    """What the scenario's grid can supply a step while it is up (``[grid]
    import_limit_w``) [Wh]: also what a live house switched to the grid gets, and what the
    service expects of a grid reported up (``service``)."""
    return cfg.grid.import_limit_w * cfg.simulation.step_s / 3600.0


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
    house: HouseModel  # the house's discrete model at the simulation's step
    house_state_c: np.ndarray  # (n, 4): its state at the start of each step [degC]
    house_geometry: HouseGeometry  # the sun's geometry of the house per step
    dni_clearsky_w_m2: np.ndarray  # pvlib's Ineichen clear-sky DNI per step [W/m2]
    grid: GridTimeline = GridTimeline()  # the default: down from the start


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
    return exogenous_of(cfg, select_period(weather, pd.Timestamp(sim.start), n_total, step))


@dataclass(frozen=True)
class PeriodParts:
    """Series of a period that :func:`exogenous_of` would derive from it, given already
    (``studies.scenario.shared_exogenous``: slices of a year's, equal bit for bit); each one
    None is computed. ``house_states``: the house's states at the step boundaries, shape
    ``(n + 1, 4)`` [degC] (``models.house.house_states``)."""

    pv_wh: np.ndarray | None = None
    pv_clearsky_model_wh: np.ndarray | None = None
    dni_clearsky_w_m2: np.ndarray | None = None
    secondary_wh: np.ndarray | None = None
    house: HouseModel | None = None
    house_geometry: HouseGeometry | None = None
    house_states: np.ndarray | None = None


def exogenous_of(cfg: ScenarioConfig, period: pd.DataFrame,
                 parts: PeriodParts = PeriodParts()) -> Exogenous:
    """The exogenous series of ``cfg`` over ``period`` (``select_period``'s rows of the
    simulated period and one horizon, on the simulation step), but for the ``parts`` given."""
    step, site = cfg.simulation.step_s, cfg.site
    pv = parts.pv_wh
    if pv is None:
        pv = pv_energy_wh(array_irradiance_w_m2(period, cfg.pv, site),
                          period["temp_air"].to_numpy(dtype=float),
                          period["wind_speed"].to_numpy(dtype=float), cfg.pv, step)
    geometry = parts.house_geometry
    if geometry is None:
        geometry = house_geometry(period.index, site.latitude_deg, site.longitude_deg, step)
    house = HouseModel.of(cfg.house, step) if parts.house is None else parts.house
    states = parts.house_states
    if states is None:
        _, states = house_states(period, house, site.latitude_deg, site.longitude_deg,
                                 geometry)
    secondary = parts.secondary_wh
    if secondary is None:
        secondary = secondary_demand_w(period.index, cfg.loads.secondary) * step / 3600.0
    clear, dni_clear = parts.pv_clearsky_model_wh, parts.dni_clearsky_w_m2
    if clear is None or dni_clear is None:
        sky = clear_sky(period, cfg)
        clear = clearsky_model_pv_wh(period, sky, cfg)
        dni_clear = sky["dni"].to_numpy(dtype=float)
    return Exogenous(
        pv_clearsky_wh=clearsky_bound_wh(clear, step),
        pv_clearsky_model_wh=clear,
        times=period.index,
        weather=period,
        pv_wh=pv,
        t_house_c=states[:-1, 1].copy(),
        secondary_wh=secondary,
        n_steps=cfg.simulation.n_steps,
        house=house,
        house_state_c=states[:-1],
        house_geometry=geometry,
        dni_clearsky_w_m2=dni_clear,
        grid=GridTimeline.of(cfg),
    )


CLEARSKY_MARGIN = 1.25
"""Measured irradiance exceeds a clear-sky model under cloud enhancement and model error;
the bound is the clear-sky PV times this margin."""

CLEARSKY_WINDOW_S = 3600
"""The bound is the largest clear-sky value within +-30 min: NSRDB values are 30-min
averages held over finer steps, so near sunrise and sunset a held value can exceed the
clear sky of the step itself several times over."""


def clear_sky(weather: pd.DataFrame, cfg: ScenarioConfig) -> pd.DataFrame:
    """pvlib's Ineichen clear sky at the site in the middle of each of the weather's steps,
    indexed by the steps' starts: columns ``ghi``, ``dni``, ``dhi`` [W/m2]."""
    site, step = cfg.site, cfg.simulation.step_s
    location = pvlib.location.Location(site.latitude_deg, site.longitude_deg,
                                       altitude=site.altitude_m)
    sky = location.get_clearsky(weather.index + pd.Timedelta(seconds=step / 2))
    sky.index = weather.index
    return sky[["ghi", "dni", "dhi"]]


def clearsky_model_pv_wh(weather: pd.DataFrame, sky: pd.DataFrame, cfg: ScenarioConfig
                         ) -> np.ndarray:
    """PV per step under the clear sky ``sky`` (:func:`clear_sky` of ``weather``), with the
    weather's air temperature and wind for the module temperature [Wh]: the clear-sky
    forecaster's base, what a house without internet computes from the sun's geometry, but
    for the module temperature, which here uses the true air temperature and wind of the
    step (a house would use its own thermometer's; the module's temperature coefficient
    makes that about 0.4 % of the PV per degC of difference)."""
    clear = sky.assign(temp_air=weather["temp_air"], wind_speed=weather["wind_speed"])
    irradiance = array_irradiance_w_m2(clear, cfg.pv, cfg.site)
    return pv_energy_wh(irradiance, clear["temp_air"].to_numpy(), clear["wind_speed"].to_numpy(),
                        cfg.pv, cfg.simulation.step_s)


def clearsky_bound_wh(clearsky_pv_wh: np.ndarray, step_s: int) -> np.ndarray:
    """Upper bound of the PV potential per step: the clear-sky PV's largest value within
    CLEARSKY_WINDOW_S, times CLEARSKY_MARGIN [Wh]."""
    window = max(1, CLEARSKY_WINDOW_S // step_s) | 1
    widest = pd.Series(clearsky_pv_wh).rolling(window, center=True, min_periods=1).max()
    return CLEARSKY_MARGIN * widest.to_numpy()
