"""PV + battery systems built from parts (the paper's section IV-A and Table II): a price
list of components, panels in parallel, batteries in series strings at the DC bus voltage
and strings in parallel, so that PV scales with the number of panels and the battery's
capacity, lower limit and charge and discharge limits with the number of strings.

The paper's parts: Canadian Solar CS6K-285 panels (285 W, $100) and Trojan SPRE 12 225
batteries (12 V, 225 Ah at the 20-hour rate, $400), two in series for 24 V; per string
5400 Wh, E_lo = 20 % (lead-acid), a normal charge limit of 810 W (0.15 C: 33.75 A at
24 V) and a discharge limit of 844.5 W, as in the base system A.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from resilient_hems.config import ScenarioConfig, parse_config


@dataclass(frozen=True)
class Panel:
    """A PV module: rated power at STC [W] and price [USD]."""

    name: str
    rated_power_w: float
    price_usd: float


@dataclass(frozen=True)
class Battery:
    """A battery unit: nominal voltage [V], capacity [Ah] at its rated discharge time, the
    usable fraction (1 - maximum depth of discharge), charge and discharge limits as
    C-rates [1/h], price [USD]."""

    name: str
    voltage_v: float
    capacity_ah: float
    min_state_of_charge: float
    charge_c_rate_per_h: float
    discharge_c_rate_per_h: float
    price_usd: float

    @property
    def energy_wh(self) -> float:
        return self.voltage_v * self.capacity_ah


CS6K_285 = Panel("Canadian Solar CS6K-285", 285.0, 100.0)
TROJAN_SPRE_12_225 = Battery("Trojan SPRE 12 225", 12.0, 225.0, 0.2, 0.15, 844.5 / 5400.0,
                             400.0)
"""The paper's parts; the discharge C-rate is the paper's 844.5 W for a 5400 Wh string."""


@dataclass(frozen=True)
class System:
    """``panels`` in parallel and ``strings`` parallel strings of ``series`` batteries."""

    name: str
    panels: int
    strings: int
    panel: Panel = CS6K_285
    battery: Battery = TROJAN_SPRE_12_225
    series: int = 2

    @property
    def batteries(self) -> int:
        return self.strings * self.series

    @property
    def cost_usd(self) -> float:
        return self.panels * self.panel.price_usd + self.batteries * self.battery.price_usd

    @property
    def bus_voltage_v(self) -> float:
        return self.series * self.battery.voltage_v

    def overrides(self) -> dict[str, dict[str, Any]]:
        """The scenario fields this system sets (the battery starts full). How the battery's
        limits are read (``battery.rate_basis``) is the scenario's, not the system's."""
        string_wh = self.series * self.battery.energy_wh
        capacity = self.strings * string_wh
        return {
            "pv": {"n_panels": self.panels, "rated_power_w": self.panel.rated_power_w},
            "battery": {
                "capacity_wh": capacity,
                "min_energy_wh": self.battery.min_state_of_charge * capacity,
                "initial_energy_wh": capacity,
                "charge_limit": self.battery.charge_c_rate_per_h * capacity,
                "discharge_limit": self.battery.discharge_c_rate_per_h * capacity,
                "voltage_v": self.bus_voltage_v,
            },
        }

    def apply(self, cfg: ScenarioConfig) -> ScenarioConfig:
        """``cfg`` with this system's PV and battery, everything else kept, the reading of
        the battery limits (``battery.rate_basis``) included: with
        ``examples/battery_limits_per_step.toml`` (REPRODUCTION.md, interpretation 3) the
        limits stay Wh per step, and they scale with the strings under either reading
        (0.15 C and 844.5 per 5400 Wh string). The one way every study sizes a scenario
        (``hems sizing``, ``hems resilience``); a ConfigError names the size, the field, the
        value and the rule."""
        data = cfg.model_dump()
        for section, fields in self.overrides().items():
            data[section] = {**data[section], **fields}
        return parse_config(data, f"size {self.name} ({self.panels} panels, {self.strings} "
                                  "battery strings)")


PAPER_SIZES = MappingProxyType({s.name: s for s in (
    System("A", 3, 1), System("B", 4, 1), System("C", 3, 2), System("D", 4, 2),
    System("E", 5, 2), System("F", 6, 2),
)})
"""The paper's Table II: A is the base system (3 panels, 2 batteries, $1100) ... F (6
panels, 4 batteries, $2200)."""
