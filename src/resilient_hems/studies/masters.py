"""Stand-alone PV + battery sizing by the procedure of G. M. Masters, *Renewable and
Efficient Electric Power Systems*, 2nd ed. (2013), stand-alone PV systems, which the paper
(section IV-A) says gave its system A: 3 panels in parallel, 2 batteries in series, 24 V.

Every step is a pure function of named quantities with units, and :func:`masters_sizing`
records each as a :class:`Step` (quantity, symbol, value, unit, formula):

1. daily demand (AC) from the loads: the fridge's compressor at its duty cycle over 24 h,
   each secondary load for its scheduled hours [Wh/day];
2. DC demand = AC demand / inverter efficiency [Wh/day], and as charge at the system
   voltage [Ah/day];
3. batteries: usable storage = daily charge x days of storage [Ah]; nominal capacity =
   usable / maximum depth of discharge [Ah]; strings in parallel = nominal / battery
   capacity, rounded; batteries in series = system voltage / battery voltage;
4. panels: charge the array must deliver = daily charge / battery round-trip efficiency
   [Ah/day]; peak sun hours = average daily insolation / 1 kW/m2 [h/day]; array current =
   that charge / peak sun hours [A]; panels in parallel = array current / (derating x
   the panel's rated current I_mp), rounded; panels in series = system voltage / V_mp,
   rounded up.

The choices the procedure leaves open are inputs of :class:`MastersInputs`, each
documented there; :func:`sensitivity` shows which of them decide the paper's result.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

import pandas as pd

from resilient_hems.config import FridgeConfig, LoadConfig, ScenarioConfig
from resilient_hems.exogenous import build_exogenous
from resilient_hems.systems import PAPER_SIZES, TROJAN_SPRE_12_225, Battery
from resilient_hems.weather import BUNDLED_YEAR, read_weather

Rounding = Literal["up", "nearest"]
InsolationBasis = Literal["year_mean", "worst_month"]

STC_IRRADIANCE_KW_M2 = 1.0
"""Peak sun: 1 kW/m2, the irradiance at which a panel's rated current is measured."""

STANDARD_VOLTAGES_V = (12.0, 24.0, 48.0)
"""The usual DC bus voltages of stand-alone systems (multiples of a 12 V battery)."""


@dataclass(frozen=True)
class PanelDatasheet:
    """A PV module's data-sheet values at STC: power [W], voltage and current at maximum
    power [V, A], open-circuit voltage [V], short-circuit current [A], price [USD]."""

    name: str
    rated_power_w: float
    vmp_v: float
    imp_a: float
    voc_v: float
    isc_a: float
    price_usd: float


CS6K_285_DATASHEET = PanelDatasheet("Canadian Solar CS6K-285", 285.0, 31.4, 9.08, 38.6, 9.64,
                                    100.0)
"""The paper's panel (Canadian Solar CS6K-285P data sheet; $100 as in the paper)."""


@dataclass(frozen=True)
class DailyLoad:
    """One load's average daily energy: ``power_w`` [W] for ``hours_per_day`` [h/day]."""

    name: str
    power_w: float
    hours_per_day: float

    @property
    def energy_wh_per_day(self) -> float:
        return self.power_w * self.hours_per_day


@dataclass(frozen=True)
class MastersInputs:
    """What the procedure needs, with the choices it leaves open.

    Attributes
    ----------
    loads : tuple of DailyLoad
        The design loads (AC side) [W, h/day].
    insolation_kwh_m2_day : float
        Average daily insolation on the array [kWh/m2/day].
    storage_days : float
        Days of storage (autonomy) [d]; the paper chose 1.
    inverter_efficiency : float
        DC to AC [-]; the paper's 0.9.
    system_voltage_v : float
        DC bus voltage [V]; an input of the procedure (the paper's 24 V).
    round_trip_efficiency : float
        Battery round trip, charge x discharge efficiency [-] (the model's 0.9 x 0.9).
    derating : float
        Multiplies the panel's rated current for dirt, ageing and heat [-]; 1 = none.
    rounding : {"up", "nearest"}
        How fractional counts become whole panels and strings: "up" never undersizes.
    panel : PanelDatasheet
    battery : Battery
        Its voltage [V], capacity [Ah] and ``1 - min_state_of_charge`` as the maximum
        depth of discharge (0.8: the paper's E_lo = 20 %).
    """

    loads: tuple[DailyLoad, ...]
    insolation_kwh_m2_day: float
    storage_days: float = 1.0
    inverter_efficiency: float = 0.9
    system_voltage_v: float = 24.0
    round_trip_efficiency: float = 0.81
    derating: float = 1.0
    rounding: Rounding = "up"
    panel: PanelDatasheet = CS6K_285_DATASHEET
    battery: Battery = TROJAN_SPRE_12_225


@dataclass(frozen=True)
class Step:
    """One named quantity of the procedure."""

    quantity: str
    symbol: str
    value: float
    unit: str
    formula: str


@dataclass(frozen=True)
class MastersResult:
    """The configuration found, with every step that led to it."""

    panels_series: int
    panels_parallel: int
    batteries_series: int
    batteries_parallel: int
    dc_voltage_v: float
    steps: tuple[Step, ...] = field(repr=False)

    @property
    def panels(self) -> int:
        return self.panels_series * self.panels_parallel

    @property
    def batteries(self) -> int:
        return self.batteries_series * self.batteries_parallel

    def cost_usd(self, inputs: MastersInputs) -> float:
        return self.panels * inputs.panel.price_usd + self.batteries * inputs.battery.price_usd

    def counts(self) -> dict[str, float]:
        """The five numbers the paper reports (JSON keys)."""
        return {"panels_series": self.panels_series, "panels_parallel": self.panels_parallel,
                "batteries_series": self.batteries_series,
                "batteries_parallel": self.batteries_parallel,
                "dc_voltage_v": self.dc_voltage_v}


PAPER_RESULT = {"panels_series": 1, "panels_parallel": 3, "batteries_series": 2,
                "batteries_parallel": 1, "dc_voltage_v": 24.0}
"""The paper's section IV-A: 3 panels in parallel, 2 batteries in series, V_d = 24 V."""


# --- the steps: pure functions -----------------------------------------------------------


def fridge_duty(t_house_c: float, t_fridge_c: float, resistance_c_per_w: float, cop: float,
                rated_power_w: float) -> float:
    """Steady-state compressor duty cycle [-] of the fridge model (paper section II-C).

    Heat leaks in at ``(T_house - T_fr) / R`` [W] and the compressor removes ``COP x
    P_rated`` [W] while on; held at ``T_fr`` on average, the fraction of time on balances
    the two: ``duty = (T_house - T_fr) / (R COP P_rated)``, clipped to [0, 1]. The model is
    linear in T_house, so the duty at the mean house temperature is the mean duty.
    """
    leak_w = (t_house_c - t_fridge_c) / resistance_c_per_w
    return min(max(leak_w / (cop * rated_power_w), 0.0), 1.0)


def scheduled_hours(start_hour: float, end_hour: float) -> float:
    """Hours per day [h/day] a load is on from ``start_hour`` to ``end_hour`` (local clock;
    an end at or before the start wraps midnight, the schedule rule of ``models.loads``)."""
    return end_hour - start_hour if end_hour > start_hour else end_hour + 24.0 - start_hour


def dc_demand_wh(ac_wh_per_day: float, inverter_efficiency: float) -> float:
    """DC energy the bus must supply per day [Wh/day] for an AC demand [Wh/day]."""
    return ac_wh_per_day / inverter_efficiency


def charge_ah(energy_wh: float, voltage_v: float) -> float:
    """Charge [Ah] of an energy [Wh] at a bus voltage [V]."""
    return energy_wh / voltage_v


def nominal_storage_ah(daily_ah: float, storage_days: float, max_depth_of_discharge: float
                       ) -> tuple[float, float]:
    """(usable storage, nominal capacity) [Ah]: the days' charge, and what a bank must be
    rated at so that the usable part is no more than its maximum depth of discharge."""
    usable = daily_ah * storage_days
    return usable, usable / max_depth_of_discharge


def whole_count(x: float, rounding: Rounding) -> int:
    """Units needed for a fractional requirement ``x`` [-], at least one: "up" is the
    ceiling (never undersized), "nearest" rounds halves up. A requirement within 1e-9 of
    a whole number is that number (a ratio like 24/12 must not become 3 by float noise)."""
    if x < 0 or not math.isfinite(x):
        raise ValueError(f"a count needs a finite requirement >= 0, got {x}")
    near = round(x)
    if abs(x - near) < 1e-9:
        return max(int(near), 1)
    return max(math.ceil(x) if rounding == "up" else math.floor(x + 0.5), 1)


def series_count(system_voltage_v: float, unit_voltage_v: float) -> int:
    """Units in series [-] so that a string reaches the system voltage: ``ceil(V / v)``."""
    return whole_count(system_voltage_v / unit_voltage_v, "up")


def pv_charge_ah(daily_ah: float, round_trip_efficiency: float) -> float:
    """Charge [Ah/day] the array must deliver so that the battery gives back ``daily_ah``
    after its round trip (the conservative reading: all of the load passes the battery)."""
    return daily_ah / round_trip_efficiency


def peak_sun_hours(insolation_kwh_m2_day: float) -> float:
    """Hours per day [h/day] of 1 kW/m2 that carry the day's insolation [kWh/m2/day]."""
    return insolation_kwh_m2_day / STC_IRRADIANCE_KW_M2


def array_current_a(pv_ah_per_day: float, sun_hours_per_day: float) -> float:
    """Array current [A] at peak sun that delivers ``pv_ah_per_day`` in the peak sun hours."""
    return pv_ah_per_day / sun_hours_per_day


# --- the procedure ------------------------------------------------------------------------


def masters_sizing(inp: MastersInputs) -> MastersResult:
    """Size panels and batteries by Masters' stand-alone procedure; every step recorded."""
    steps: list[Step] = []

    def step(quantity: str, symbol: str, value: float, unit: str, formula: str) -> float:
        steps.append(Step(quantity, symbol, float(value), unit, formula))
        return value

    ac = 0.0
    for load in inp.loads:
        ac += step(f"daily energy of {load.name}", f"E_{load.name}", load.energy_wh_per_day,
                   "Wh/day", f"{load.power_w:g} W x {load.hours_per_day:.4g} h/day")
    step("daily demand (AC)", "E_ac", ac, "Wh/day", "sum of the loads")
    e_dc = step("daily demand (DC)", "E_dc", dc_demand_wh(ac, inp.inverter_efficiency),
                "Wh/day", f"E_ac / eta_inv (eta_inv = {inp.inverter_efficiency:g})")
    v = step("system DC voltage", "V_dc", inp.system_voltage_v, "V", "input (design choice)")
    q = step("daily charge at V_dc", "Q_load", charge_ah(e_dc, v), "Ah/day", "E_dc / V_dc")
    # batteries
    b = inp.battery
    mdod = step("maximum depth of discharge", "MDOD", 1.0 - b.min_state_of_charge, "-",
                f"1 - E_lo/E_hi ({b.name})")
    usable, nominal = nominal_storage_ah(q, inp.storage_days, mdod)
    step("days of storage", "D", inp.storage_days, "d", "input")
    step("usable storage", "Q_usable", usable, "Ah", "Q_load x D")
    step("nominal battery capacity", "Q_nom", nominal, "Ah", "Q_usable / MDOD")
    strings_raw = step("battery strings needed", "n_b,raw", nominal / b.capacity_ah, "-",
                       f"Q_nom / C_bat (C_bat = {b.capacity_ah:g} Ah, 20-h rate)")
    b_par = int(step("batteries in parallel", "n_b,par", whole_count(strings_raw, inp.rounding),
                     "-", f"round {inp.rounding}(n_b,raw)"))
    b_ser = int(step("batteries in series", "n_b,ser", series_count(v, b.voltage_v), "-",
                     f"ceil(V_dc / V_bat) (V_bat = {b.voltage_v:g} V)"))
    # panels
    p = inp.panel
    eta_rt = inp.round_trip_efficiency
    q_pv = step("charge from the array", "Q_pv", pv_charge_ah(q, eta_rt), "Ah/day",
                f"Q_load / eta_rt (eta_rt = {eta_rt:g})")
    step("average daily insolation", "H", inp.insolation_kwh_m2_day, "kWh/m2/day", "input")
    psh = step("peak sun hours", "PSH", peak_sun_hours(inp.insolation_kwh_m2_day), "h/day",
               "H / 1 kW/m2")
    i_arr = step("array current", "I_array", array_current_a(q_pv, psh), "A", "Q_pv / PSH")
    i_mod = step("module current (derated)", "I_mod", inp.derating * p.imp_a, "A",
                 f"derating x I_mp (derating = {inp.derating:g}, I_mp = {p.imp_a:g} A)")
    par_raw = step("panels in parallel needed", "n_p,raw", i_arr / i_mod, "-", "I_array / I_mod")
    p_par = int(step("panels in parallel", "n_p,par", whole_count(par_raw, inp.rounding), "-",
                     f"round {inp.rounding}(n_p,raw)"))
    p_ser = int(step("panels in series", "n_p,ser", series_count(v, p.vmp_v), "-",
                     f"ceil(V_dc / V_mp) (V_mp = {p.vmp_v:g} V)"))
    # the charge controller's ratings follow from the result (not a sizing decision)
    step("array open-circuit voltage", "V_oc,array", p_ser * p.voc_v, "V", "n_p,ser x V_oc")
    step("array short-circuit current", "I_sc,array", p_par * p.isc_a, "A", "n_p,par x I_sc")
    step("array rated power", "P_array", p_ser * p_par * p.rated_power_w, "W",
         "n_p,ser x n_p,par x P_rated")
    step("battery bank energy", "E_bank", b_ser * b_par * b.voltage_v * b.capacity_ah, "Wh",
         "n_b,ser x n_b,par x V_bat x C_bat")
    return MastersResult(p_ser, p_par, b_ser, b_par, float(v), tuple(steps))


# --- inputs from the scenario and the data --------------------------------------------------


def daily_insolation_kwh_m2(weather: pd.DataFrame) -> pd.Series:
    """GHI summed per local calendar day [kWh/m2/day] (each row the mean over its step)."""
    step_h = (weather.index[1] - weather.index[0]).total_seconds() / 3600.0
    return weather["ghi"].resample("D").sum() * step_h / 1000.0


def gainesville_insolation() -> dict[str, Any]:
    """The bundled year's insolation (Gainesville 2017, NSRDB, horizontal): the mean over
    the year's days and the worst (lowest) monthly mean [kWh/m2/day]."""
    weather = read_weather(BUNDLED_YEAR, fill_gaps=True)  # one row is missing in the source
    daily = daily_insolation_kwh_m2(weather)
    monthly = daily.groupby(daily.index.month).mean()
    worst = int(monthly.idxmin())
    return {"year_mean": float(daily.mean()), "days": len(daily),
            "worst_month": worst, "worst_month_mean": float(monthly.loc[worst]),
            "monthly_mean": {int(k): float(x) for k, x in monthly.items()}}


def mean_house_temperature_c(cfg: ScenarioConfig) -> float:
    """Mean indoor temperature [degC] of the house model (AC off) over the scenario's
    simulated period (default: the Irma week, the outage the system is sized for)."""
    exo = build_exogenous(cfg)
    return float(exo.t_house_c[: exo.n_steps].mean())


def paper_loads(fridge: FridgeConfig, secondary: Sequence[LoadConfig], t_house_c: float
                ) -> dict[str, DailyLoad]:
    """The paper's loads by name: the fridge at its steady-state duty (:func:`fridge_duty`
    at ``t_house_c`` with the fridge held at the middle of its band) over 24 h, and each
    secondary load group at its count x power for its scheduled hours."""
    mid = 0.5 * (fridge.t_low_c + fridge.t_high_c)
    duty = fridge_duty(t_house_c, mid, fridge.resistance_c_per_w, fridge.cop,
                       fridge.rated_power_w)
    loads = {"fridge": DailyLoad("fridge", fridge.rated_power_w, 24.0 * duty)}
    for s in secondary:
        loads[s.name] = DailyLoad(s.name, s.count * s.power_w,
                                  scheduled_hours(s.start_hour, s.end_hour))
    return loads


DEFAULT_LOADS = ("fridge",)
"""The design load of the defaults: the primary load only, the one choice of load that
gives the paper's system A. With every load the paper lists (fridge, lights, fans: 5.28
kWh/day) the procedure gives 7 panels and 2 strings (4 batteries). Three panels need
2 < n_p,raw <= 3, i.e. a design demand of 1.59-2.38 kWh/day AC (rounding up, no
derating, the year's mean insolation), and one string at most 3.89 kWh/day: the fans'
3.12 kWh/day alone are too much, the fridge (1.87) and fridge + lights (2.16) fit.
Rounding up (the textbook's rule: a fraction of a panel cannot be bought), the fridge
alone gives system A with or without a 0.9 current derating, fridge + lights only
without; :func:`sensitivity` tabulates all of it."""


def inputs_from_config(
    cfg: ScenarioConfig,
    loads: Iterable[str] = DEFAULT_LOADS,
    insolation: InsolationBasis = "year_mean",
    t_house_c: float | None = None,
    sun: dict[str, Any] | None = None,
    **choices: Any,
) -> tuple[MastersInputs, dict[str, Any]]:
    """The procedure's inputs for the scenario's loads and Gainesville's insolation, and
    the context they came from (house temperature, fridge duty, every load, insolation).

    ``t_house_c`` and ``sun`` (:func:`gainesville_insolation`) skip their computation
    when given; ``choices`` set further :class:`MastersInputs` fields (``derating``,
    ``rounding``, ``storage_days``, ...). The round-trip and inverter efficiencies come
    from the scenario's battery and inverter; ValueError on an unknown load name.
    """
    t_house = mean_house_temperature_c(cfg) if t_house_c is None else t_house_c
    sun = gainesville_insolation() if sun is None else sun
    available = paper_loads(cfg.fridge, cfg.loads.secondary, t_house)
    chosen = list(dict.fromkeys(loads))
    unknown = [n for n in chosen if n not in available]
    if unknown or not chosen:
        raise ValueError(f"unknown load {unknown[0]!r}; choose from {', '.join(available)}"
                         if unknown else "no load chosen")
    h = sun["year_mean"] if insolation == "year_mean" else sun["worst_month_mean"]
    b = cfg.battery
    inp = MastersInputs(
        loads=tuple(available[n] for n in chosen), insolation_kwh_m2_day=h,
        inverter_efficiency=cfg.inverter.efficiency, system_voltage_v=b.voltage_v,
        round_trip_efficiency=b.eta_charge * b.eta_discharge, **choices)
    context = {"t_house_mean_c": t_house,
               "fridge_duty": available["fridge"].hours_per_day / 24.0,
               "loads_wh_per_day": {n: x.energy_wh_per_day for n, x in available.items()},
               "insolation": sun, "insolation_basis": insolation}
    return inp, context


def sensitivity(inp: MastersInputs, all_loads: Sequence[DailyLoad], sun: dict[str, Any]
                ) -> list[dict[str, Any]]:
    """The result for every combination of the open choices: design load (the fridge; the
    fridge and the first secondary group; all loads), insolation basis (year mean, worst
    month), rounding (up, nearest) and derating (1, 0.9); each row says whether it gives
    the paper's configuration."""
    fridge = [x for x in all_loads if x.name == "fridge"]
    sets = {"fridge": fridge, "+".join(x.name for x in all_loads[:2]): list(all_loads[:2]),
            "all": list(all_loads)}
    rows = []
    for name, chosen in sets.items():
        for basis in ("year_mean", "worst_month"):
            h = sun["year_mean"] if basis == "year_mean" else sun["worst_month_mean"]
            for rounding in ("up", "nearest"):
                for derating in (1.0, 0.9):
                    r = masters_sizing(replace(inp, loads=tuple(chosen), rounding=rounding,
                                               insolation_kwh_m2_day=h, derating=derating))
                    rows.append({"loads": name,
                                 "demand_ac_wh_per_day": sum(x.energy_wh_per_day
                                                             for x in chosen),
                                 "insolation": basis, "rounding": rounding,
                                 "derating": derating, **r.counts(),
                                 "matches_paper": r.counts() == PAPER_RESULT})
    return rows


def report(inp: MastersInputs, result: MastersResult, context: dict[str, Any],
           all_loads: Sequence[DailyLoad]) -> dict[str, Any]:
    """Everything ``hems masters --json`` prints: the five counts, the
    inputs, the steps, the context, the paper's result, the counts with all the loads
    (``all_loads``) and the sensitivity rows."""
    paper_a = PAPER_SIZES["A"]
    return {
        **result.counts(),
        "panels": result.panels,
        "batteries": result.batteries,
        "cost_usd": result.cost_usd(inp),
        "matches_paper": result.counts() == PAPER_RESULT,
        "paper": {**PAPER_RESULT, "size": "A", "cost_usd": paper_a.cost_usd},
        "inputs": asdict(inp),
        "context": context,
        "steps": [asdict(s) for s in result.steps],
        # the same choices with every load the paper lists, beside whatever was chosen
        "all_loads": {"loads": [x.name for x in all_loads],
                      "demand_ac_wh_per_day": sum(x.energy_wh_per_day for x in all_loads),
                      **masters_sizing(replace(inp, loads=tuple(all_loads))).counts()},
        "sensitivity": sensitivity(inp, all_loads, context["insolation"]),
    }


def masters_report(
    cfg: ScenarioConfig,
    loads: Iterable[str] = DEFAULT_LOADS,
    insolation: InsolationBasis = "year_mean",
    *,
    t_house_c: float | None = None,
    sun: dict[str, Any] | None = None,
    **choices: Any,
) -> dict[str, Any]:
    """:func:`inputs_from_config`, :func:`masters_sizing` and :func:`report` in one call:
    the procedure for the scenario's loads and Gainesville's insolation."""
    t_house = mean_house_temperature_c(cfg) if t_house_c is None else t_house_c
    sun = gainesville_insolation() if sun is None else sun
    inp, context = inputs_from_config(cfg, loads, insolation, t_house_c=t_house, sun=sun,
                                      **choices)
    everything = list(paper_loads(cfg.fridge, cfg.loads.secondary, t_house).values())
    return report(inp, masters_sizing(inp), context, everything)
