"""Battery as a bucket of energy, paper eq. (2), with the plant's charge and discharge
limits of eqs. (16)-(17).

The paper bounds a charge by ``E_hi - E`` and a discharge by ``E - E_lo``; with
efficiencies below one the second lets the bucket fall below ``E_lo`` by a factor
``1/eta_dc``. Here the limits are the exact ones, ``(E_hi - E)/eta_c`` and
``eta_dc (E - E_lo)``, so the energy never leaves ``[E_lo, E_hi]``.
"""

from __future__ import annotations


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
