"""Validated configuration of a scenario: site, weather, PV, battery, fridge, house, loads,
controller and simulation.

Every section is a frozen pydantic model whose defaults are the paper's values
(Gaikwad, Raman, Barooah, "Smart Home Energy Management System for Power System
Resiliency"), with the unit in each field's name or description. The same objects are the
parameter objects of the component models, so the plant and the controller read one truth.
Unknown keys are rejected, so a misspelt field never silently falls back to a default.
Every number has a finite range plausible for one home (shown by ``hems config show``):
NaN and infinity, booleans and numeric strings are rejected, not coerced.
"""

from __future__ import annotations

import math
import tomllib
from datetime import datetime
from enum import StrEnum
from pathlib import Path
from typing import Any, Literal, Self

from pydantic import Field, ValidationError, field_validator, model_validator

from resilient_hems.config_fields import Section, fields_toml, related_error, toml_value
from resilient_hems.config_fields import num_field as num
from resilient_hems.food_safety import DEFAULT_RULES, FoodSafetyRules
from resilient_hems.userfiles import NotRegularFile, TooLarge, read_regular_file

# In steps: days * 86400 / step_s is computed in floating point, so 0.7 d at 60 s comes out
# as 1007.9999999999999 steps, and an exact modulo rejected it.
_WHOLE_STEP_TOL = 1e-9


class SiteConfig(Section):
    """Where the house is; used for solar position (house model, tilted PV)."""

    latitude_deg: float = num(29.65, -90, 90, "latitude [deg N]")
    longitude_deg: float = num(-82.32, -180, 180, "longitude [deg E]")
    altitude_m: float = num(54.0, -500, 9000, "altitude [m]")


class WeatherConfig(Section):
    """Weather input. ``path = ""`` selects the bundled Irma week (NSRDB, Gainesville 2017)."""

    # 4096 = PATH_MAX on Linux: a longer path cannot be opened, and fails as OSError deep
    # in the weather reader instead of here.
    path: str = Field(
        "", strict=True, max_length=4096,
        description="CSV or NSRDB PSM file; empty = bundled Irma week",
    )
    fill_gaps: bool = Field(
        False, strict=True, description="repair gaps by time interpolation instead of failing"
    )


class PVConfig(Section):
    """PV array, paper eq. (1)-(2). Defaults: 3 x Canadian Solar CS6K-285."""

    n_panels: int = num(3, 0, 200, "number of panels in parallel [-]")
    rated_power_w: float = num(285.0, 1, 1000, "rated power per panel [W]")
    gamma_pct_per_c: float = num(-0.39, -2, 0, "temperature coefficient of power [%/degC]")
    g_std_w_m2: float = num(1000.0, 100, 1500, "irradiance at STC [W/m2]")
    t_std_c: float = num(25.0, -50, 100, "cell temperature at STC [degC]")
    u0_w_m2k: float = num(25.0, 1, 100, "Faiman constant heat loss [W/(m2 K)]")
    u1_w_m3sk: float = num(6.84, 0, 50, "Faiman wind heat loss [W/(m2 K) per m/s]")
    plane: Literal["horizontal", "tilted"] = Field(
        "horizontal", description="G = GHI (paper) or plane-of-array irradiance via pvlib"
    )
    tilt_deg: float = num(29.65, 0, 90, "tilt when plane = tilted [deg]")
    azimuth_deg: float = num(180.0, 0, 360, "azimuth, 180 = south [deg]", hi_open=True)


class RateBasis(StrEnum):
    """How the paper's battery limits 810 and 844.5 (printed as "Wh") are read."""

    POWER_W = "power_w"  # a power limit; per-step energy = limit x dt
    ENERGY_PER_STEP_WH = "energy_per_step_wh"  # already an energy per 10-min step


# 1 MWh, ten times a large home (a 100 kWh EV pack as storage): examples/unlimited_battery.toml
# uses it as a battery that never runs out. The MPC's DP copes (about 0.4 GB and 22 s per
# simulated day, against 0.2 GB and 8 s at 100 kWh); at 1e7 Wh a day takes over 3 minutes and
# at 1e8 Wh its grid passes 4 GB.
_MAX_BATTERY_WH = 1e6
# A 200 A service at 240 V: no home charges or discharges faster.
_MAX_BATTERY_RATE = 5e4


class BatteryConfig(Section):
    """Battery bucket, paper eq. (2). Defaults: 2 x Trojan SPRE 12 225 in series (24 V)."""

    capacity_wh: float = num(5400.0, 100, _MAX_BATTERY_WH, "upper energy limit E_hi [Wh]")
    min_energy_wh: float = num(1080.0, 0, _MAX_BATTERY_WH, "lower energy limit E_lo [Wh]")
    charge_limit: float = num(
        810.0, 1, _MAX_BATTERY_RATE, "normal charge limit E_c (W, or Wh/step, see rate_basis)"
    )
    discharge_limit: float = num(
        844.5, 1, _MAX_BATTERY_RATE, "discharge limit E_dc (W, or Wh/step, see rate_basis)"
    )
    rate_basis: RateBasis = Field(
        RateBasis.POWER_W,
        description="power_w: limits are W (810 W = 33.75 A at 24 V); energy_per_step_wh",
    )
    eta_charge: float = num(0.9, 0.5, 1, "charge efficiency [-]")
    eta_discharge: float = num(0.9, 0.5, 1, "discharge efficiency [-]")
    fast_charge_factor: float = num(2.0, 1, 10, "fast charge = factor x normal limit [-]")
    initial_energy_wh: float = num(5400.0, 0, _MAX_BATTERY_WH, "E_bat(0) [Wh]")
    voltage_v: float = num(24.0, 6, 1000, "system DC voltage [V]")

    @model_validator(mode="after")
    def _limits_ordered(self) -> Self:
        if self.min_energy_wh >= self.capacity_wh:
            raise related_error("min_energy_wh", self.min_energy_wh,
                           f"must be below capacity_wh ({self.capacity_wh})")
        if not self.min_energy_wh <= self.initial_energy_wh <= self.capacity_wh:
            raise related_error(
                "initial_energy_wh", self.initial_energy_wh,
                f"must lie between min_energy_wh ({self.min_energy_wh}) and capacity_wh "
                f"({self.capacity_wh})",
            )
        return self

    def charge_wh_per_step(self, dt_s: float) -> float:
        """Normal-mode charge limit as energy per step [Wh]."""
        return _per_step(self.charge_limit, self.rate_basis, dt_s)

    def discharge_wh_per_step(self, dt_s: float) -> float:
        """Discharge limit as energy per step [Wh]."""
        return _per_step(self.discharge_limit, self.rate_basis, dt_s)


def _per_step(limit: float, basis: RateBasis, dt_s: float) -> float:
    return limit * dt_s / 3600.0 if basis is RateBasis.POWER_W else limit


class InverterConfig(Section):
    """DC/AC inverter between the battery bus and the house loads."""

    efficiency: float = num(0.9, 0.5, 1, "inverter efficiency eta_inv [-]")


class FridgeConfig(Section):
    """Refrigerator, paper section II-C (Costanzo et al. 2013 grey-box model)."""

    rated_power_w: float = num(250.0, 10, 2000, "compressor power [W]")
    capacitance_j_per_c: float = num(8937.4, 100, 1e7, "C_fr [J/degC]")
    resistance_c_per_w: float = num(1.4749, 0.01, 100, "R_fr [degC/W]")
    cop: float = num(0.2324, 0.01, 10, "coefficient of performance [-]")
    t_low_c: float = num(0.0, -30, 20, "lower band limit [degC]")
    t_high_c: float = num(4.0, -30, 20, "upper band limit [degC]")
    initial_temp_c: float = num(2.0, -30, 50, "T_fr(0) [degC]")

    @model_validator(mode="after")
    def _band_ordered(self) -> Self:
        if self.t_low_c >= self.t_high_c:
            raise related_error("t_low_c", self.t_low_c,
                                f"must be below t_high_c ({self.t_high_c})")
        return self


# A house's conductances run from about 1 W/degC (one superinsulated element) to 1e4 W/degC
# (a leaky barn), and its capacitances from 1e4 J/degC (the air of a small room) to 1e9 J/degC
# (250 t of masonry); within these the matrix exponential and the steady-state solve stay
# well conditioned, while R = 1e-300 overflows them.
_R_HOUSE = (1e-4, 1.0)
_C_HOUSE = (1e4, 1e9)


class HouseConfig(Section):
    """Linear RC house of Cui et al. 2019 (four states), AC off. Units W, J, degC, m2."""

    r_wall_c_per_w: float = num(0.0134, *_R_HOUSE, "R_w [degC/W]")
    r_attic_c_per_w: float = num(0.0235, *_R_HOUSE, "R_attic [degC/W]")
    r_roof_c_per_w: float = num(0.00156, *_R_HOUSE, "R_roof [degC/W]")
    r_internal_mass_c_per_w: float = num(0.00171, *_R_HOUSE, "R_im [degC/W]")
    r_window_c_per_w: float = num(0.021, *_R_HOUSE, "R_win [degC/W]")
    c_wall_j_per_c: float = num(10383364.0, *_C_HOUSE, "C_w [J/degC]")
    c_air_j_per_c: float = num(8665588.0, *_C_HOUSE, "C_in [J/degC]")
    c_attic_j_per_c: float = num(704168.0, *_C_HOUSE, "C_attic [J/degC]")
    c_internal_mass_j_per_c: float = num(23396403.0, *_C_HOUSE, "C_im [J/degC]")
    n_people: int = num(4, 0, 50, "occupants [-]")
    gain_per_person_w: float = num(100.0, 0, 500, "sensible gain per person [W]")
    appliance_gain_w: float = num(225.0, 0, 1e4, "appliance gain [W]")
    c1_internal: float = num(0.691, 0, 1, "internal gain factor C1 [-]")
    c2_ac: float = num(0.784, 0, 1, "AC gain factor C2 [-]")
    c3_solar: float = num(0.1, 0, 1, "solar gain factor C3 [-]")
    window_area_m2: float = num(10.0, 0, 100, "area of each of 4 windows [m2]")
    shgc: float = num(0.8, 0, 1, "solar heat gain coefficient [-]")
    wall_area_m2: float = num(33.0, 0, 1000, "area of each of 4 walls [m2]")
    roof_area_m2: float = num(100.0, 0, 2000, "flat roof area [m2]")
    absorptance: float = num(0.9, 0, 1, "solar absorptance alpha [-]")
    infiltration_w_per_c: float = num(
        0.0, 0, 1e4, "infiltration conductance (not given by the paper) [W/degC]"
    )
    warmup_days: int = num(7, 0, 60, "days of first-day weather run before the start [d]")


class LoadConfig(Section):
    """One secondary load group on a daily schedule (local clock hours)."""

    name: str = Field(..., strict=True, min_length=1, max_length=100)
    count: int = num(..., 0, 100, "number of units [-]")
    power_w: float = num(..., 0, 5000, "rated power per unit [W]")
    start_hour: float = num(..., 0, 24, "daily switch-on [h]", hi_open=True)
    end_hour: float = num(..., 0, 24, "daily switch-off [h]; below start wraps midnight")

    @model_validator(mode="after")
    def _nonempty_window(self) -> Self:
        if self.start_hour == self.end_hour % 24 and self.end_hour != 24:
            raise related_error(
                "end_hour", self.end_hour,
                f"equals start_hour ({self.start_hour}) of load '{self.name}'; "
                "the schedule is empty",
            )
        return self


def _paper_loads() -> list[LoadConfig]:
    return [
        LoadConfig(name="lights", count=6, power_w=8.0, start_hour=18.0, end_hour=24.0),
        LoadConfig(name="fans", count=4, power_w=65.0, start_hour=21.0, end_hour=9.0),
    ]


class LoadsConfig(Section):
    """Secondary loads (lights, fans) on one switch, as in the paper, and an always-on load.

    ``always_on_w``: the controller's own host and the network gear (router, modem), an AC
    load the plant serves whenever the AC bus is up and that no command switches off; the
    MPC's, the baseline's and the safe default's energy balances reserve it, so the service
    never sheds itself. 0 (the default, the paper's house): none, and every run as before."""

    always_on_w: float = num(
        0.0, 0, 5000, "always-on AC load (controller host, router), never shed [W]")
    secondary: list[LoadConfig] = Field(default_factory=_paper_loads, max_length=100)


class Shortfall(StrEnum):
    """What the plant does when PV plus battery cannot supply the commanded loads."""

    BROWNOUT = "brownout"  # the inverter drops the whole AC bus for the step
    SHED_SECONDARY = "shed_secondary"  # secondary circuit shed first, then the fridge


class GridConfig(Section):
    """The utility grid: up until an outage, and a storm watch before it.

    ``outage_start = ""`` (the default, the paper's setting): the grid is down from the
    run's first step, and every run is what it was before this section existed. Otherwise
    the grid is up in every step that starts before ``outage_start`` (the timeline's
    resolution is the step: the step it falls in keeps the grid whole) and down from then
    to the run's end (no restoration). While it is up it supplies up to ``import_limit_w``
    at the battery's DC bus, like the PV (so the loads still pass the inverter's loss), to
    the loads first and the battery's charger after (``sim.plant``). ``warning_h`` hours
    before the outage the controller learns its time (a storm watch) and plans for it
    (``control.supervisor``); 0: it learns only when the grid goes."""

    outage_start: str = Field(
        "", strict=True, max_length=64,
        description="when the grid goes down for the rest of the run, ISO 8601 with its UTC "
        "offset (2017-09-11T00:00:00-05:00); empty = down from the run's start",
    )
    # A 40-A 240-V circuit (9.6 kW) rounded up: above the paper's house's loads and its
    # battery's fast charge together, so by default the limit never binds; 0 would be an
    # outage, which outage_start says.
    import_limit_w: float = num(
        10000.0, 0, 1e5, "what the grid can supply while it is up [W]", lo_open=True)
    warning_h: float = num(
        0.0, 0, 720, "the controller learns of the outage this long before outage_start (a "
        "storm watch); 0 = no warning [h]")

    @field_validator("outage_start", mode="before")
    @classmethod
    def _as_text(cls, value: Any) -> Any:
        # a TOML offset date-time arrives as a datetime: the same instant as its text
        return value.isoformat() if isinstance(value, datetime) else value

    @field_validator("outage_start")
    @classmethod
    def _is_time(cls, value: str) -> str:
        if not value:
            return value
        try:
            when = datetime.fromisoformat(value)
        except ValueError:
            raise ValueError("not an ISO 8601 time (e.g. 2017-09-11T00:00:00-05:00), nor "
                             "empty") from None
        if when.utcoffset() is None:
            raise ValueError("needs a UTC offset (e.g. -05:00)")
        return value

    @model_validator(mode="after")
    def _warning_has_an_outage(self) -> Self:
        if self.warning_h > 0 and not self.outage_start:
            raise related_error("warning_h", self.warning_h,
                                "needs an outage_start to warn of (the grid is down from the "
                                "start)")
        return self

    @property
    def outage_at(self) -> datetime | None:
        """When the grid goes down; None: down from the run's start."""
        return datetime.fromisoformat(self.outage_start) if self.outage_start else None


class ControllerConfig(Section):
    """MPC settings, paper section III-A and IV-B."""

    horizon_steps: int = num(144, 1, 2000, "N [steps]")
    weights: Literal["paper", "priority"] = Field(
        "priority", description="paper = lambda (1,1,1,10) exactly; priority = scaled"
    )
    controller_model: Literal["paper", "loss_aware"] = Field(
        "loss_aware",
        description="loss_aware: the plant's charge, discharge and inverter losses; paper: "
        "eta_con = 1 and no inverter loss, as printed (a plan that empties the modelled "
        "battery then empties the real one early)",
    )
    solver: Literal["dp", "dp_numpy", "hybrid", "milp"] = Field(
        "dp",
        description="dp = exact dynamic programme on a grid; hybrid = DP plan as MIP start, "
        "HiGHS proves the gap; milp = HiGHS alone",
    )
    dp_grid_scale: int = num(
        1, 1, 8,
        "dp: how many times finer the DP's grid is (every spacing, of the guide pass, the "
        "tube pass and the refinement, divided by it; the tube's and refinement's widths "
        "kept in Wh): 1 = the shipped grid; a convergence study's knob (a week on system A "
        "cost 2.7x the CPU at 2, 8.4x at 4: REPRODUCTION.md, Knife-edge nights) [-]",
    )
    mip_rel_gap: float = num(0.01, 0, 1, "relative MIP gap [-]")
    time_limit_s: float = num(5.0, 0.01, 3600, "solver time limit [s]")
    # Above time_limit_s, so that HiGHS's own limit (and its incumbent) ends a solve first
    # and the deadline only catches a solver that overruns it; the DP's 25 ms never comes
    # near it. Below time_limit_s it cuts every long MILP solve before HiGHS can stop it.
    solve_deadline_s: float = num(
        6.0, 0.01, 3600,
        "wall-clock deadline of one MPC solve; past it the step falls back and the solve is "
        "abandoned [s]",
    )
    gamma_min: float = num(-1.0, -10, 0, "lower bound of Gamma [-]")
    gamma_max: float = num(2.0, 0, 10, "upper bound of Gamma [-]")
    threads: int = num(1, 1, 64, "solver threads [-]")
    robust: Literal["none", "pv_quantile"] = Field(
        "none",
        description="pv_quantile: plan on the PV forecast lowered by robust_z times its own "
        "recent relative RMSE at each lead (control/robust.py)",
    )
    robust_z: float = num(1.0, 0, 5, "pv_quantile: standard errors of margin [-]")
    robust_memory_days: float = num(
        3.0, 0.1, 60, "pv_quantile: time constant of the forecast-error memory [d]")
    # The paper's charge rule, c = 1 if E_pv > E_hl, with the shed loads' zero house load
    # says yes; REPRODUCTION.md, interpretation 12, measures the other reading.
    baseline_charges_when_shed: bool = Field(
        True,
        description="the baseline charges from PV while it sheds every load (the paper's "
        "rule as printed); false: no charging in those steps",
    )


class SimulationConfig(Section):
    """Closed-loop run."""

    # Not strict: a config shipped to a worker as JSON-mode data carries it as a string.
    start: datetime = Field(
        datetime.fromisoformat("2017-09-11T00:00:00-05:00"), description="first step"
    )
    days: float = num(7.0, 0, 366, "simulated period [d]", lo_open=True)
    step_s: int = num(600, 60, 3600, "time step dt [s]; must divide a day (86400 s)")
    shortfall: Shortfall = Field(Shortfall.BROWNOUT, description="plant rule on energy shortfall")

    @model_validator(mode="after")
    def _whole_steps(self) -> Self:
        if self.start.tzinfo is None:
            raise related_error("start", self.start.isoformat(), "needs a UTC offset")
        steps = self.days * 86400 / self.step_s
        if abs(steps - round(steps)) > _WHOLE_STEP_TOL:
            raise related_error("days", self.days,
                           f"is not a whole number of {self.step_s}-s steps ({steps:.12g})")
        if round(steps) < 1:
            raise related_error("days", self.days, f"is shorter than one {self.step_s}-s step")
        return self

    @property
    def n_steps(self) -> int:
        return round(self.days * 86400 / self.step_s)


class SupervisorConfig(Section):
    """Safety envelope around every controller: readings, forecasts, deadline, leases.

    Measurement and forecast checks, the deadline of a step's decision and the lease of
    the commands sent."""

    max_measurement_age_s: float = num(
        300.0, 1, 86400, "older readings count as missing; a reading is due every step [s]"
    )
    max_estimate_steps: int = num(
        6, 0, 1000, "steps a model estimate may replace a reading [steps]"
    )
    forecast_tolerance_wh: float = num(
        30.0, 0, 1e6, "PV forecast error that counts as gross disagreement [Wh/step]"
    )
    correction_steps: int = num(
        6, 0, 1000, "steps of PV forecast replaced after a disagreement"
    )
    # Wall clock per step, measured around forecast, estimate and decide (in simulation as
    # in a house); generous by default, so that only a hung or runaway part trips it: the
    # MPC's own solve deadline (controller.solve_deadline_s) acts long before.
    step_deadline_s: float = num(
        600.0, 0.001, 86400,
        "wall-clock deadline of a step's forecast, estimate and decision; past it, or when "
        "one of them raises, the step takes the safe default [s]",
    )
    command_lease_steps: int = num(
        2, 1, 1000,
        "a command expires this many steps after the start of its step; a house still "
        "holding it then follows its own thermostat and sheds the secondary circuit [steps]",
    )


class FaultConfig(Section):
    """Faults injected into the closed loop (all off by default), reproducible by seed."""

    seed: int = num(0, 0, 2**32 - 1, "random seed of every injected fault")
    solver_failure_rate: float = num(
        0.0, 0, 1, "probability that an MPC solve returns no plan [-]"
    )
    sensor_dropout_rate: float = num(
        0.0, 0, 1, "probability that a measurement is missing (NaN) [-]"
    )
    sensor_stale_rate: float = num(
        0.0, 0, 1, "probability that a sensor freezes for stale_steps [-]"
    )
    stale_steps: int = num(6, 1, 1000, "length of a frozen spell [steps]")
    sensor_noise_c: float = num(0.0, 0, 10, "fridge sensor noise sd [degC]")
    sensor_noise_wh: float = num(0.0, 0, 1000, "battery sensor noise sd [Wh]")
    forecast_gap_rate: float = num(
        0.0, 0, 1, "probability of a NaN block in a step's forecast [-]"
    )
    forecast_gap_steps: int = num(12, 1, 1000, "NaN block length [steps]")
    forecast_short_rate: float = num(
        0.0, 0, 1, "probability that a forecast is cut short [-]"
    )
    forecast_pv_scale: float = num(
        1.0, 0, 10, "PV forecast = scale x truth (1 = perfect) [-]"
    )
    forecaster_failure_rate: float = num(
        0.0, 0, 1, "probability that the forecaster raises in a step, which then takes the "
        "supervisor's safe default [-]")
    flow_meter_error_pct: float = num(
        0.0, 0, 50, "the battery's flow meters read charge this much high and discharge this "
        "much low (a coulomb counter's drift, optimistic both ways) [%]")
    # A 10-s opening swaps about 0.3 m3 of 30-degC air for 3-degC air: 0.3 m3 x 1.2 kg/m3 x
    # 1005 J/(kg K) x 27 K = 9.8 kJ; half of it reaches the paper's small thermal mass
    # (8937 J/degC, the cabinet's air and shelves): about 0.5 degC an opening.
    door_openings_per_day: float = num(
        0.0, 0, 200, "fridge door openings, at random between 07:00 and 22:00 [1/d]")
    door_opening_heat_j: float = num(
        5000.0, 0, 1e6, "heat one door opening lets into the fridge [J]")

    @property
    def active(self) -> bool:
        return any(
            getattr(self, f) > 0
            for f in ("solver_failure_rate", "sensor_dropout_rate", "sensor_stale_rate",
                      "sensor_noise_c", "sensor_noise_wh", "forecast_gap_rate",
                      "forecast_short_rate", "flow_meter_error_pct",
                      "forecaster_failure_rate")
        ) or self.forecast_pv_scale != 1.0


class ForecastKind(StrEnum):
    """Where the controller's forecast of PV, house temperature and secondary demand comes
    from (``forecast``)."""

    PERFECT = "perfect"  # the truth (the paper's setting)
    PERSISTENCE = "persistence"  # the house's own measurements of the day before
    CLEARSKY = "clearsky"  # pvlib's clear sky at the site times a measured clear-sky index
    NOISY = "noisy"  # the truth with a seeded error that grows with lead time


class ForecastConfig(Section):
    """The forecaster every controller plans from; perfect = the paper's setting.

    ``persistence`` and ``clearsky`` need no internet: the house's own PV
    measurements and the sun's geometry. ``noisy`` is the truth with a seeded error."""

    kind: ForecastKind = Field(ForecastKind.PERFECT, description="perfect, persistence, "
                               "clearsky or noisy")
    persistence: Literal["yesterday", "yesterday_scaled", "last_hour"] = Field(
        "yesterday_scaled",
        description="persistence: yesterday's values as they were, yesterday's PV scaled by "
        "the recent clear-sky index, or the last hour's mean held",
    )
    clearsky_index_h: float = num(
        2.0, 0.5, 24, "persistence, clearsky: hours of measured PV the clear-sky index is "
        "estimated from [h]")
    pv_error_pct: float = num(
        0.0, 0, 200, "noisy: RMSE of the PV forecast at 24 h lead, in % of the RMS of the "
        "true PV at the same steps [%]")
    bias_pct: float = num(0.0, -90, 200, "noisy: the PV forecast is this much too high [%]")
    correlation_h: float = num(
        3.0, 0.1, 240, "noisy: correlation time of the error along the forecast's steps [h]")
    cloud_events_per_day: float = num(
        0.0, 0, 24, "noisy: unforeseen cloud events (the forecast misses a dip) [1/d]")
    cloud_event_h: float = num(2.0, 0.1, 24, "noisy: length of a cloud event [h]")
    cloud_event_depth: float = num(
        0.7, 0, 1, "noisy: share of the PV a cloud event takes away, unforeseen [-]")
    seed: int = num(0, 0, 2**32 - 1, "noisy: random seed of the forecast error")


class EstimatorKind(StrEnum):
    """How the state the controller plans from is estimated from the readings (``estimate``)."""

    NONE = "none"  # the readings as read; the models propagate a missing one
    KALMAN = "kalman"  # Kalman filters on the fridge's and the battery's models


class EstimatorConfig(Section):
    """The state estimator between the readings and the controller.

    ``none`` uses each valid reading as read and propagates the last state through the
    models while one is missing; ``kalman`` filters the readings with the fridge's and the
    battery's models. The sensors' noise is the one configured in ``[faults]``, floored by
    the minima here (``estimate``)."""

    kind: EstimatorKind = Field(EstimatorKind.NONE, description="none or kalman")
    fridge_sensor: bool = Field(
        True, strict=True,
        description="false: the house has no fridge thermometer; the fridge is the model run "
        "on the compressor's on/off history from the band's middle")
    battery_sensor: bool = Field(
        True, strict=True,
        description="false: no battery gauge; the energy is counted from the served flows "
        "(coulomb counting), from full at the start and again whenever the charge "
        "controller reports the battery full")
    fridge_process_sd_c: float = num(
        0.05, 0, 10, "kalman: the fridge model's error per step (door openings, load) [degC]")
    battery_process_sd_wh: float = num(
        2.0, 0, 1000, "kalman: the battery's energy balance error per step [Wh]")
    min_fridge_sensor_sd_c: float = num(
        0.05, 0.001, 10, "kalman: the fridge sensor's noise at least (its resolution) [degC]")
    min_battery_sensor_sd_wh: float = num(
        5.0, 0.01, 1000, "kalman: the battery sensor's noise at least [Wh]")


class FoodSafetyConfig(Section):
    """Food-safety rules every run is judged by (``food_safety``): USDA / FoodSafety.gov,
    "Food Safety During Power Outage"; CDC, "Keep Food Safe After a Disaster or Emergency".
    The defaults are ``food_safety.DEFAULT_RULES`` (one source); conventions there."""

    usda_temp_c: float = num(DEFAULT_RULES.usda_temp_c, -10, 20,
                             "perishables are at risk above this: 40 F = 4.444 degC [degC]")
    usda_max_h: float = num(DEFAULT_RULES.usda_max_h, 0, 72,
                            "USDA: discard after more than this above usda_temp_c in all [h]")
    cdc_max_no_power_h: float = num(DEFAULT_RULES.cdc_max_no_power_h, 0, 72,
                                    "CDC (the paper's rule): discard after this long without "
                                    "power in all [h]")

    def rules(self) -> FoodSafetyRules:
        """These thresholds as the food-safety module's rules."""
        return FoodSafetyRules(**self.model_dump())


class ScenarioConfig(Section):
    """A whole scenario. ``hems config show`` prints it as TOML."""

    site: SiteConfig = Field(default_factory=SiteConfig)
    weather: WeatherConfig = Field(default_factory=WeatherConfig)
    pv: PVConfig = Field(default_factory=PVConfig)
    battery: BatteryConfig = Field(default_factory=BatteryConfig)
    inverter: InverterConfig = Field(default_factory=InverterConfig)
    fridge: FridgeConfig = Field(default_factory=FridgeConfig)
    house: HouseConfig = Field(default_factory=HouseConfig)
    loads: LoadsConfig = Field(default_factory=LoadsConfig)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    simulation: SimulationConfig = Field(default_factory=SimulationConfig)
    grid: GridConfig = Field(default_factory=GridConfig)
    supervisor: SupervisorConfig = Field(default_factory=SupervisorConfig)
    faults: FaultConfig = Field(default_factory=FaultConfig)
    forecast: ForecastConfig = Field(default_factory=ForecastConfig)
    estimator: EstimatorConfig = Field(default_factory=EstimatorConfig)
    food_safety: FoodSafetyConfig = Field(default_factory=FoodSafetyConfig)

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        step = self.simulation.step_s
        if 86400 % step:
            near = [d for d in range(1, 86401) if 86400 % d == 0]
            below = max(d for d in near if d < step)
            above = min((d for d in near if d > step), default=below)
            raise related_error(
                "simulation.step_s", step,
                f"must divide a day (86400 s), e.g. {below} or {above}: the daily patterns "
                "(the secondary schedule, a lost forecast filled from the same time the day "
                "before, the house model's warm-up day) are whole numbers of steps")
        return self

    def updated(self, **sections: dict[str, Any]) -> ScenarioConfig:
        """A copy with some fields of some sections replaced, validated again."""
        data = self.model_dump()
        for name, fields in sections.items():
            data[name] = {**data[name], **fields}
        return ScenarioConfig.model_validate(data)


class ConfigError(ValueError):
    """A configuration that fails validation; the message names field, value and rule."""


_MAX_SHOWN = 80  # characters of a value quoted in a message (a path may be 4096)


def _shown(value: Any) -> str:
    text = (toml_value(value) if isinstance(value, bool | int | float | str | datetime)
            else repr(value))
    if len(text) > _MAX_SHOWN:
        text = f"{text[:_MAX_SHOWN - 20]}... ({len(text)} characters)"
    return text


def _rule(e: Any) -> str:
    value = e.get("input")
    if isinstance(value, float) and not math.isfinite(value):
        # an int field reports NaN as "not a valid integer", which hides what is wrong
        return "not a finite number"
    if e["type"] == "value_error":
        return str(e["ctx"]["error"])
    if e["type"] == "extra_forbidden":
        return "not a known field (check the spelling against hems config show)"
    msg = str(e["msg"])
    return msg[len("Input "):] if msg.startswith("Input ") else msg


def _format_errors(err: ValidationError, source: str) -> str:
    """One line per error: ``section.field = value: rule``."""
    lines = [f"invalid configuration in {source}:"]
    for e in err.errors():
        parts = [str(p) for p in e["loc"]]
        if e["type"] == "related_fields":
            ctx = e["ctx"]
            parts.append(ctx["field"])
            value, rule = ctx["value"], ctx["rule"]
        else:
            value, rule = e.get("input"), _rule(e)
        loc = ".".join(parts) or "(top level)"
        shown = "" if isinstance(value, dict) else f" = {_shown(value)}"
        lines.append(f"  {loc}{shown}: {rule}")
    return "\n".join(lines)


def parse_config(data: dict[str, Any], source: str = "<dict>") -> ScenarioConfig:
    """Validate a nested dict into a scenario, raising ConfigError with readable messages."""
    try:
        return ScenarioConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_errors(err, source)) from None


MAX_CONFIG_BYTES = 1 << 20
"""Largest scenario TOML read [B]: ``hems config show`` writes about 8 KB, so 1 MiB is room
for any comment a user adds, and a ``--config`` naming something else (a data file,
``/dev/zero``) ends at once instead of when memory runs out."""


def load_config(path: str | Path | None) -> ScenarioConfig:
    """Read a TOML scenario; ``None`` gives the defaults (the paper's base case).

    Only a regular file of at most :data:`MAX_CONFIG_BYTES` is read (a FIFO or a device is
    refused before it is opened); every failure is a :class:`ConfigError` naming the file.
    """
    if path is None:
        return ScenarioConfig()
    path = Path(path)
    try:
        raw = read_regular_file(path, MAX_CONFIG_BYTES)
    except OSError as err:
        raise ConfigError(f"cannot read configuration {path}: {err.strerror}") from None
    except NotRegularFile as err:
        raise ConfigError(f"cannot read configuration {path}: {err}; give the path of a "
                          "scenario TOML (hems config show writes one)") from None
    except TooLarge as err:
        raise ConfigError(
            f"cannot read configuration {path}: {err} for a scenario TOML (MAX_CONFIG_BYTES; "
            "hems config show writes about 8 KB); check that it names a scenario TOML"
        ) from None
    try:
        # TOML is UTF-8 by definition; the locale's encoding must not decide. A BOM, as
        # some Windows editors write, is not an error.
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise ConfigError(
            f"{path} is not UTF-8 text (byte {err.start} is 0x{raw[err.start]:02x}); "
            "save it as UTF-8"
        ) from None
    try:
        data = tomllib.loads(text)
        return parse_config(data, str(path))
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path} is not valid TOML: {err}") from None
    except RecursionError:  # tomllib, and pydantic, recurse once per level of nesting
        raise ConfigError(
            f"{path}: arrays or inline tables nested too deeply to be read (past Python's "
            "recursion limit); a scenario TOML needs only a few levels, check the file"
        ) from None


def to_toml(config: ScenarioConfig) -> str:
    """The scenario as TOML, each field followed by its description and range as a comment."""
    out: list[str] = []
    for section_name in ScenarioConfig.model_fields:
        section = getattr(config, section_name)
        if section_name == "loads":
            out.append(f"[loads]  # {type(section).__doc__.splitlines()[0]}")
            out.extend(line for line in fields_toml(section)
                       if not line.startswith("secondary = "))
            out.append("")
            for load in section.secondary:
                out.append("[[loads.secondary]]")
                out.extend(fields_toml(load))
                out.append("")
            continue
        out.append(f"[{section_name}]  # {type(section).__doc__.splitlines()[0]}")
        out.extend(fields_toml(section))
        out.append("")
    return "\n".join(out)
