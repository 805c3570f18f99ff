"""Validated configuration of a scenario: site, weather, PV, battery, fridge, house, loads,
controller and simulation.

Every section is a frozen pydantic model whose defaults are the paper's values
(Gaikwad, Raman, Barooah, "Smart Home Energy Management System for Power System
Resiliency"), with the unit in each field's name or description. The same objects are the
parameter objects of the component models, so the plant and the controller read one truth.
Unknown keys are rejected, so a misspelt field never silently falls back to a default.
"""

from __future__ import annotations

import tomllib
from datetime import datetime
from enum import StrEnum
from pathlib import Path
from typing import Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class SiteConfig(_Section):
    """Where the house is; used for solar position (house model, tilted PV)."""

    latitude_deg: float = Field(29.65, ge=-90, le=90, description="latitude [deg N]")
    longitude_deg: float = Field(-82.32, ge=-180, le=180, description="longitude [deg E]")
    altitude_m: float = Field(54.0, ge=-500, le=9000, description="altitude [m]")


class WeatherConfig(_Section):
    """Weather input. ``path = ""`` selects the bundled Irma week (NSRDB, Gainesville 2017)."""

    path: str = Field("", description="CSV or NSRDB PSM file; empty = bundled Irma week")
    fill_gaps: bool = Field(
        False, description="repair gaps by time interpolation instead of failing"
    )


class PVConfig(_Section):
    """PV array, paper eq. (1)-(2). Defaults: 3 x Canadian Solar CS6K-285."""

    n_panels: int = Field(3, ge=0, le=1000, description="number of panels in parallel [-]")
    rated_power_w: float = Field(285.0, gt=0, le=1000, description="rated power per panel [W]")
    gamma_pct_per_c: float = Field(
        -0.39, ge=-2, le=0, description="temperature coefficient of power [%/degC]"
    )
    g_std_w_m2: float = Field(1000.0, gt=0, description="irradiance at STC [W/m2]")
    t_std_c: float = Field(25.0, ge=-50, le=100, description="cell temperature at STC [degC]")
    u0_w_m2k: float = Field(25.0, gt=0, description="Faiman constant heat loss [W/(m2 K)]")
    u1_w_m3sk: float = Field(
        6.84, ge=0, description="Faiman wind heat loss [W/(m2 K) per m/s]"
    )
    plane: Literal["horizontal", "tilted"] = Field(
        "horizontal", description="G = GHI (paper) or plane-of-array irradiance via pvlib"
    )
    tilt_deg: float = Field(29.65, ge=0, le=90, description="tilt when plane = tilted [deg]")
    azimuth_deg: float = Field(180.0, ge=0, lt=360, description="azimuth, 180 = south [deg]")


class RateBasis(StrEnum):
    """How the paper's battery limits 810 and 844.5 (printed as "Wh") are read."""

    POWER_W = "power_w"  # a power limit; per-step energy = limit x dt
    ENERGY_PER_STEP_WH = "energy_per_step_wh"  # already an energy per 10-min step


class BatteryConfig(_Section):
    """Battery bucket, paper eq. (2). Defaults: 2 x Trojan SPRE 12 225 in series (24 V)."""

    capacity_wh: float = Field(5400.0, gt=0, description="upper energy limit E_hi [Wh]")
    min_energy_wh: float = Field(1080.0, ge=0, description="lower energy limit E_lo [Wh]")
    charge_limit: float = Field(
        810.0, gt=0, description="normal charge limit E_c (W, or Wh/step, see rate_basis)"
    )
    discharge_limit: float = Field(
        844.5, gt=0, description="discharge limit E_dc (W, or Wh/step, see rate_basis)"
    )
    rate_basis: RateBasis = Field(
        RateBasis.POWER_W,
        description="power_w: limits are W (810 W = 33.75 A at 24 V); energy_per_step_wh",
    )
    eta_charge: float = Field(0.9, gt=0, le=1, description="charge efficiency [-]")
    eta_discharge: float = Field(0.9, gt=0, le=1, description="discharge efficiency [-]")
    fast_charge_factor: float = Field(
        2.0, ge=1, le=10, description="fast charge = factor x normal limit [-]"
    )
    initial_energy_wh: float = Field(5400.0, ge=0, description="E_bat(0) [Wh]")
    voltage_v: float = Field(24.0, gt=0, description="system DC voltage [V]")

    @model_validator(mode="after")
    def _limits_ordered(self) -> Self:
        if self.min_energy_wh >= self.capacity_wh:
            raise ValueError(
                f"min_energy_wh ({self.min_energy_wh}) must be below capacity_wh "
                f"({self.capacity_wh})"
            )
        if not self.min_energy_wh <= self.initial_energy_wh <= self.capacity_wh:
            raise ValueError(
                f"initial_energy_wh ({self.initial_energy_wh}) must lie in "
                f"[min_energy_wh, capacity_wh] = [{self.min_energy_wh}, {self.capacity_wh}]"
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


class InverterConfig(_Section):
    """DC/AC inverter between the battery bus and the house loads."""

    efficiency: float = Field(0.9, gt=0, le=1, description="inverter efficiency eta_inv [-]")


class FridgeConfig(_Section):
    """Refrigerator, paper section II-C (Costanzo et al. 2013 grey-box model)."""

    rated_power_w: float = Field(250.0, gt=0, le=5000, description="compressor power [W]")
    capacitance_j_per_c: float = Field(8937.4, gt=0, description="C_fr [J/degC]")
    resistance_c_per_w: float = Field(1.4749, gt=0, description="R_fr [degC/W]")
    cop: float = Field(0.2324, gt=0, le=10, description="coefficient of performance [-]")
    t_low_c: float = Field(0.0, ge=-30, le=20, description="lower band limit [degC]")
    t_high_c: float = Field(4.0, ge=-30, le=20, description="upper band limit [degC]")
    initial_temp_c: float = Field(2.0, ge=-30, le=50, description="T_fr(0) [degC]")

    @model_validator(mode="after")
    def _band_ordered(self) -> Self:
        if self.t_low_c >= self.t_high_c:
            raise ValueError(
                f"t_low_c ({self.t_low_c}) must be below t_high_c ({self.t_high_c})"
            )
        return self


class HouseConfig(_Section):
    """Linear RC house of Cui et al. 2019 (four states), AC off. Units W, J, degC, m2."""

    r_wall_c_per_w: float = Field(0.0134, gt=0, description="R_w [degC/W]")
    r_attic_c_per_w: float = Field(0.0235, gt=0, description="R_attic [degC/W]")
    r_roof_c_per_w: float = Field(0.00156, gt=0, description="R_roof [degC/W]")
    r_internal_mass_c_per_w: float = Field(0.00171, gt=0, description="R_im [degC/W]")
    r_window_c_per_w: float = Field(0.021, gt=0, description="R_win [degC/W]")
    c_wall_j_per_c: float = Field(10383364.0, gt=0, description="C_w [J/degC]")
    c_air_j_per_c: float = Field(8665588.0, gt=0, description="C_in [J/degC]")
    c_attic_j_per_c: float = Field(704168.0, gt=0, description="C_attic [J/degC]")
    c_internal_mass_j_per_c: float = Field(23396403.0, gt=0, description="C_im [J/degC]")
    n_people: int = Field(4, ge=0, le=100, description="occupants [-]")
    gain_per_person_w: float = Field(100.0, ge=0, description="sensible gain per person [W]")
    appliance_gain_w: float = Field(225.0, ge=0, description="appliance gain [W]")
    c1_internal: float = Field(0.691, ge=0, le=1, description="internal gain factor C1 [-]")
    c2_ac: float = Field(0.784, ge=0, le=1, description="AC gain factor C2 [-]")
    c3_solar: float = Field(0.1, ge=0, le=1, description="solar gain factor C3 [-]")
    window_area_m2: float = Field(10.0, ge=0, description="area of each of 4 windows [m2]")
    shgc: float = Field(0.8, ge=0, le=1, description="solar heat gain coefficient [-]")
    wall_area_m2: float = Field(33.0, ge=0, description="area of each of 4 walls [m2]")
    roof_area_m2: float = Field(100.0, ge=0, description="flat roof area [m2]")
    absorptance: float = Field(0.9, ge=0, le=1, description="solar absorptance alpha [-]")
    infiltration_w_per_c: float = Field(
        0.0, ge=0, description="infiltration conductance (not given by the paper) [W/degC]"
    )
    warmup_days: int = Field(
        7, ge=0, le=60, description="days of first-day weather run before the start [d]"
    )


class LoadConfig(_Section):
    """One secondary load group on a daily schedule (local clock hours)."""

    name: str = Field(..., min_length=1)
    count: int = Field(..., ge=0, le=1000, description="number of units [-]")
    power_w: float = Field(..., ge=0, le=10000, description="rated power per unit [W]")
    start_hour: float = Field(..., ge=0, lt=24, description="daily switch-on [h]")
    end_hour: float = Field(
        ..., ge=0, le=24, description="daily switch-off [h]; below start wraps midnight"
    )

    @model_validator(mode="after")
    def _nonempty_window(self) -> Self:
        if self.start_hour == self.end_hour % 24 and self.end_hour != 24:
            raise ValueError(
                f"load '{self.name}': start_hour ({self.start_hour}) equals end_hour "
                f"({self.end_hour}); the schedule is empty"
            )
        return self


def _paper_loads() -> list[LoadConfig]:
    return [
        LoadConfig(name="lights", count=6, power_w=8.0, start_hour=18.0, end_hour=24.0),
        LoadConfig(name="fans", count=4, power_w=65.0, start_hour=21.0, end_hour=9.0),
    ]


class LoadsConfig(_Section):
    """Secondary loads (lights, fans): served together by one switch, as in the paper."""

    secondary: list[LoadConfig] = Field(default_factory=_paper_loads)


class Shortfall(StrEnum):
    """What the plant does when PV plus battery cannot supply the commanded loads."""

    BROWNOUT = "brownout"  # the inverter drops the whole AC bus for the step
    SHED_SECONDARY = "shed_secondary"  # secondary circuit shed first, then the fridge


class ControllerConfig(_Section):
    """MPC settings, paper section III-A and IV-B."""

    horizon_steps: int = Field(144, ge=1, le=2000, description="N [steps]")
    weights: Literal["paper", "priority"] = Field(
        "priority", description="paper = lambda (1,1,1,10) exactly; priority = scaled"
    )
    controller_model: Literal["paper", "loss_aware"] = Field(
        "loss_aware",
        description="loss_aware: the plant's charge, discharge and inverter losses; paper: "
        "eta_con = 1 and no inverter loss, as printed (a plan that empties the modelled "
        "battery then empties the real one early)",
    )
    solver: Literal["dp", "hybrid", "milp"] = Field(
        "dp",
        description="dp = exact dynamic programme on a grid; hybrid = DP plan as MIP start, "
        "HiGHS proves the gap; milp = HiGHS alone",
    )
    mip_rel_gap: float = Field(0.01, ge=0, le=1, description="relative MIP gap [-]")
    time_limit_s: float = Field(5.0, gt=0, le=3600, description="solver time limit [s]")
    gamma_min: float = Field(-1.0, le=0, ge=-10, description="lower bound of Gamma [-]")
    gamma_max: float = Field(2.0, ge=0, le=10, description="upper bound of Gamma [-]")
    threads: int = Field(1, ge=1, le=64, description="solver threads [-]")


class SimulationConfig(_Section):
    """Closed-loop run."""

    start: datetime = Field(
        datetime.fromisoformat("2017-09-11T00:00:00-05:00"), description="first step"
    )
    days: float = Field(7.0, gt=0, le=366, description="simulated period [d]")
    step_s: int = Field(600, ge=60, le=3600, description="time step dt [s]")
    shortfall: Shortfall = Field(Shortfall.BROWNOUT, description="plant rule on energy shortfall")

    @model_validator(mode="after")
    def _whole_steps(self) -> Self:
        if self.start.tzinfo is None:
            raise ValueError(f"start ({self.start.isoformat()}) needs a UTC offset")
        if (self.days * 86400) % self.step_s:
            raise ValueError(f"days ({self.days}) is not a whole number of {self.step_s}-s steps")
        return self

    @property
    def n_steps(self) -> int:
        return round(self.days * 86400 / self.step_s)


class SupervisorConfig(_Section):
    """Safety envelope around every controller: measurement and forecast checks."""

    max_measurement_age_s: float = Field(
        300.0, gt=0, description="older readings count as missing; a reading is due every step [s]"
    )
    max_estimate_steps: int = Field(
        6, ge=0, le=1000, description="steps a model estimate may replace a reading [steps]"
    )
    safe_duty_steps: int = Field(
        3, ge=1, le=100, description="safe default: compressor on 1 step in this many [steps]"
    )
    forecast_tolerance_wh: float = Field(
        30.0, ge=0, description="PV forecast error that counts as gross disagreement [Wh/step]"
    )
    correction_steps: int = Field(
        6, ge=0, le=1000, description="steps of PV forecast replaced after a disagreement"
    )


class FaultConfig(_Section):
    """Faults injected into the closed loop (all off by default), reproducible by seed."""

    seed: int = Field(0, ge=0, description="random seed of every injected fault")
    solver_failure_rate: float = Field(
        0.0, ge=0, le=1, description="probability that an MPC solve returns no plan [-]"
    )
    sensor_dropout_rate: float = Field(
        0.0, ge=0, le=1, description="probability that a measurement is missing (NaN) [-]"
    )
    sensor_stale_rate: float = Field(
        0.0, ge=0, le=1, description="probability that a sensor freezes for stale_steps [-]"
    )
    stale_steps: int = Field(6, ge=1, le=1000, description="length of a frozen spell [steps]")
    sensor_noise_c: float = Field(0.0, ge=0, le=10, description="fridge sensor noise sd [degC]")
    sensor_noise_wh: float = Field(0.0, ge=0, le=1000, description="battery sensor noise sd [Wh]")
    forecast_gap_rate: float = Field(
        0.0, ge=0, le=1, description="probability of a NaN block in a step's forecast [-]"
    )
    forecast_gap_steps: int = Field(12, ge=1, le=1000, description="NaN block length [steps]")
    forecast_short_rate: float = Field(
        0.0, ge=0, le=1, description="probability that a forecast is cut short [-]"
    )
    forecast_pv_scale: float = Field(
        1.0, ge=0, le=10, description="PV forecast = scale x truth (1 = perfect) [-]"
    )

    @property
    def active(self) -> bool:
        return any(
            getattr(self, f) > 0
            for f in ("solver_failure_rate", "sensor_dropout_rate", "sensor_stale_rate",
                      "sensor_noise_c", "sensor_noise_wh", "forecast_gap_rate",
                      "forecast_short_rate")
        ) or self.forecast_pv_scale != 1.0


class ScenarioConfig(_Section):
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
    supervisor: SupervisorConfig = Field(default_factory=SupervisorConfig)
    faults: FaultConfig = Field(default_factory=FaultConfig)

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if 86400 % self.simulation.step_s:
            raise ValueError(
                f"simulation.step_s ({self.simulation.step_s}) must divide a day (86400 s)"
            )
        return self

    def updated(self, **sections: dict[str, Any]) -> ScenarioConfig:
        """A copy with some fields of some sections replaced, validated again."""
        data = self.model_dump()
        for name, fields in sections.items():
            data[name] = {**data[name], **fields}
        return ScenarioConfig.model_validate(data)


class ConfigError(ValueError):
    """A configuration that fails validation; the message names field, value and rule."""


def _format_errors(err: ValidationError, source: str) -> str:
    lines = [f"invalid configuration in {source}:"]
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
        value = e.get("input")
        shown = "" if isinstance(value, dict) else f" = {value!r}"
        lines.append(f"  {loc}{shown}: {e['msg']}")
    return "\n".join(lines)


def parse_config(data: dict[str, Any], source: str = "<dict>") -> ScenarioConfig:
    """Validate a nested dict into a scenario, raising ConfigError with readable messages."""
    try:
        return ScenarioConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_errors(err, source)) from None


def load_config(path: str | Path | None) -> ScenarioConfig:
    """Read a TOML scenario; ``None`` gives the defaults (the paper's base case)."""
    if path is None:
        return ScenarioConfig()
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"cannot read configuration {path}: {err.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path} is not valid TOML: {err}") from None
    return parse_config(data, str(path))


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, datetime):
        return value.isoformat()
    return '"' + str(value).replace("\\", "\\\\").replace('"', '\\"') + '"'


def to_toml(config: ScenarioConfig) -> str:
    """The scenario as TOML, each field followed by its description as a comment."""
    out: list[str] = []
    for section_name in ScenarioConfig.model_fields:
        section = getattr(config, section_name)
        if section_name == "loads":
            for load in section.secondary:
                out.append("[[loads.secondary]]")
                out.extend(_fields_toml(load))
                out.append("")
            continue
        out.append(f"[{section_name}]  # {type(section).__doc__.splitlines()[0]}")
        out.extend(_fields_toml(section))
        out.append("")
    return "\n".join(out)


def _fields_toml(section: BaseModel) -> list[str]:
    lines = []
    for name, field in type(section).model_fields.items():
        value = getattr(section, name)
        line = f"{name} = {_toml_value(value)}"
        if field.description:
            line += f"  # {field.description}"
        lines.append(line)
    return lines

