"""The plant: the simulated truth that applied commands act on, paper eqs. (13)-(17).

Two choices the paper leaves open are made here and documented in REPRODUCTION.md:

* The battery sits on the DC bus, so whenever the house draws more than PV delivers the
  battery supplies the deficit if it can (a charge controller cannot stop that without
  disconnecting the loads); the paper's discharge command ``d`` therefore gates nothing
  and is only recorded. The charge command ``c`` and the rate ``x_bat`` gate charging.
* When PV plus the battery cannot meet the commanded loads (a *shortfall*), the rule is
  ``config.simulation.shortfall``: ``brownout`` drops the whole AC bus for the step (what
  an inverter at its low-voltage disconnect does, and exactly the paper's baseline rule of
  energising the loads only if the combined demand is covered), ``shed_secondary`` sheds
  the secondary circuit first and keeps the fridge if that alone can be supplied.
"""

from __future__ import annotations

from dataclasses import dataclass

from resilient_hems.config import ScenarioConfig, Shortfall
from resilient_hems.models.battery import charge_wh, discharge_wh, next_energy_wh
from resilient_hems.models.fridge import FridgeDynamics, fridge_dynamics, next_temperature_c


@dataclass(frozen=True)
class PlantParams:
    """Everything the plant needs for one step, in per-step energies [Wh]."""

    fridge: FridgeDynamics
    e_lo_wh: float
    e_hi_wh: float
    charge_limit_wh: float  # normal-mode limit per step; fast = x_bat = 2 times it
    discharge_limit_wh: float
    eta_charge: float
    eta_discharge: float
    eta_inverter: float
    shortfall: Shortfall


def plant_params(cfg: ScenarioConfig) -> PlantParams:
    """The plant of a scenario."""
    b, step = cfg.battery, cfg.simulation.step_s
    return PlantParams(
        fridge=fridge_dynamics(cfg.fridge, step),
        e_lo_wh=b.min_energy_wh,
        e_hi_wh=b.capacity_wh,
        charge_limit_wh=b.charge_wh_per_step(step),
        discharge_limit_wh=b.discharge_wh_per_step(step),
        eta_charge=b.eta_charge,
        eta_discharge=b.eta_discharge,
        eta_inverter=cfg.inverter.efficiency,
        shortfall=cfg.simulation.shortfall,
    )


@dataclass(frozen=True)
class Command:
    """Applied commands: loads on/off and the charge controller's c and x_bat (1 or 2)."""

    u_fr: int
    u_s: int
    charge: int = 1
    rate: float = 1.0  # x_bat: multiple of the normal charge limit (2 = fast)
    discharge: int = 1


@dataclass(frozen=True)
class StepResult:
    """State after the step and every energy flow during it [Wh]."""

    t_fr_c: float
    e_bat_wh: float
    fridge_on: int  # compressor actually powered
    secondary_on: int
    shortfall: int  # the commanded loads could not all be supplied
    house_load_wh: float  # DC energy drawn by the inverter, (E_fr + E_s)/eta_inv
    pv_used_wh: float
    pv_spilled_wh: float
    charge_wh: float
    discharge_wh: float


def _served(cmd: Command, secondary_wh: float, p: PlantParams) -> tuple[int, int, float]:
    load = (cmd.u_fr * p.fridge.energy_on_wh + cmd.u_s * secondary_wh) / p.eta_inverter
    return cmd.u_fr, cmd.u_s, load


def plant_step(
    t_fr_c: float,
    e_bat_wh: float,
    cmd: Command,
    pv_wh: float,
    t_house_c: float,
    secondary_wh: float,
    p: PlantParams,
) -> StepResult:
    """Advance the plant one step under ``cmd`` with PV potential ``pv_wh``."""
    available = pv_wh + discharge_wh(
        float("inf"), e_bat_wh, p.e_lo_wh, p.discharge_limit_wh, p.eta_discharge
    )
    fr, s, load = _served(cmd, secondary_wh, p)
    short = int(load > available + 1e-9)
    if short:
        keep_fridge = p.shortfall is Shortfall.SHED_SECONDARY
        fr, s, load = _served(Command(u_fr=cmd.u_fr * keep_fridge, u_s=0), secondary_wh, p)
        if load > available + 1e-9:
            fr, load = 0, 0.0
    if pv_wh >= load:
        # a brown-out leaves the charge controller working: PV still charges at normal rate
        charging = cmd.charge or short
        rate = max(cmd.rate, 1.0)
        c = charge_wh(pv_wh - load, e_bat_wh, p.e_hi_wh, rate * p.charge_limit_wh, p.eta_charge)
        c *= charging
        d = 0.0
        pv_used = load + c
    else:
        c = 0.0
        d = discharge_wh(load - pv_wh, e_bat_wh, p.e_lo_wh, p.discharge_limit_wh, p.eta_discharge)
        pv_used = pv_wh
    return StepResult(
        t_fr_c=float(next_temperature_c(t_fr_c, fr, t_house_c, p.fridge)),
        e_bat_wh=next_energy_wh(e_bat_wh, c, d, p.eta_charge, p.eta_discharge),
        fridge_on=fr,
        secondary_on=s,
        shortfall=short,
        house_load_wh=load,
        pv_used_wh=pv_used,
        pv_spilled_wh=pv_wh - pv_used,
        charge_wh=c,
        discharge_wh=d,
    )
