"""Battery as a bucket of energy, paper eq. (2), with the plant's charge and discharge
limits of eqs. (16)-(17).

The paper bounds a charge by ``E_hi - E`` and a discharge by ``E - E_lo``; with
efficiencies below one the second lets the bucket fall below ``E_lo`` by a factor
``1/eta_dc``. Here the limits are the exact ones, ``(E_hi - E)/eta_c`` and
``eta_dc (E - E_lo)``, so the energy never leaves ``[E_lo, E_hi]``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from resilient_hems.config import BatteryConfig


@dataclass(frozen=True)
class BatteryParams:
    """The battery over one step: energy limits, per-step flow limits [Wh], efficiencies."""

    e_lo_wh: float
    e_hi_wh: float
    charge_limit_wh: float  # normal-mode charge limit per step, the paper's E_c
    discharge_limit_wh: float  # output limit per step, the paper's E_dc
    eta_charge: float
    eta_discharge: float


def battery_params(cfg: BatteryConfig, step_s: float) -> BatteryParams:
    """The battery of a configuration for steps of ``step_s`` seconds."""
    return BatteryParams(
        e_lo_wh=cfg.min_energy_wh,
        e_hi_wh=cfg.capacity_wh,
        charge_limit_wh=cfg.charge_wh_per_step(step_s),
        discharge_limit_wh=cfg.discharge_wh_per_step(step_s),
        eta_charge=cfg.eta_charge,
        eta_discharge=cfg.eta_discharge,
    )


def lossless(p: BatteryParams, discharge_limit_wh: float) -> BatteryParams:
    """The paper's controller view of the battery: eta_c = eta_dc = 1 (eq. (9) as printed)
    and its own discharge limit."""
    return replace(p, eta_charge=1.0, eta_discharge=1.0, discharge_limit_wh=discharge_limit_wh)


def charge_wh(
    surplus_wh: float, energy_wh: float, capacity_wh: float, limit_wh: float, eta_charge: float
) -> float:
    """Energy the battery absorbs from a PV surplus in one step [Wh] (>= 0)."""
    headroom = max(capacity_wh - energy_wh, 0.0) / eta_charge
    return max(min(surplus_wh, headroom, limit_wh), 0.0)


def discharge_wh(
    deficit_wh: float, energy_wh: float, min_energy_wh: float, limit_wh: float, eta_dis: float
) -> float:
    """Energy the battery delivers towards a deficit in one step [Wh] (>= 0)."""
    available = max(energy_wh - min_energy_wh, 0.0) * eta_dis
    return max(min(deficit_wh, available, limit_wh), 0.0)


def next_energy_wh(
    energy_wh: float, charge: float, discharge: float, eta_charge: float, eta_dis: float
) -> float:
    """``E(k+1) = E(k) + eta_c E_c - E_dc / eta_dc`` [Wh], paper eq. (2)."""
    return energy_wh + eta_charge * charge - discharge / eta_dis


def bus_step_wh(
    energy_wh: float, net_wh: float, charge_cap_wh: float, p: BatteryParams
) -> tuple[float, float]:
    """(E', charge) after one step in which the DC bus has ``net_wh`` of PV over load: a
    surplus charges up to ``charge_cap_wh`` and never past e_hi; a deficit is drawn from the
    battery in full (the controller model's step: whether that overdraws e_lo or the
    discharge limit is the caller's test, not a clip) [Wh]."""
    if net_wh >= 0:
        charge = charge_wh(net_wh, energy_wh, p.e_hi_wh, charge_cap_wh, p.eta_charge)
        return next_energy_wh(energy_wh, charge, 0.0, p.eta_charge, p.eta_discharge), charge
    return next_energy_wh(energy_wh, 0.0, -net_wh, p.eta_charge, p.eta_discharge), 0.0
