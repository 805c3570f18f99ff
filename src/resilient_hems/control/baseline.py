"""The paper's rule-based baseline (section III-C): a dead-band thermostat and a charge
controller with normal charging only; the loads are energised only when PV plus the
battery can cover the combined demand of the step.
"""

from __future__ import annotations

from dataclasses import dataclass

from resilient_hems.control.base import Decision, Forecast, Observation
from resilient_hems.models.battery import discharge_wh
from resilient_hems.sim.plant import Command, PlantParams


def thermostat(t_fr_c: float, was_on: int, t_low_c: float, t_high_c: float) -> int:
    """Dead-band rule: on at or above the upper limit, off at or below the lower one."""
    if t_fr_c >= t_high_c:
        return 1
    if t_fr_c <= t_low_c:
        return 0
    return was_on


@dataclass
class BaselineController:
    """Thermostat + charge controller. Keeps the thermostat's latch between steps."""

    plant: PlantParams
    t_low_c: float
    t_high_c: float
    name: str = "baseline"
    wants_cooling: int = 0

    def decide(self, obs: Observation, forecast: Forecast) -> Decision:
        self.wants_cooling = thermostat(obs.t_fr_c, self.wants_cooling, self.t_low_c, self.t_high_c)
        return Decision(command=self.command(obs, forecast), source=self.name)

    def command(self, obs: Observation, forecast: Forecast) -> Command:
        """This step's command from the current latch (no state change)."""
        p = self.plant
        u_s = int(forecast.secondary_wh[0] > 0)
        load = (self.wants_cooling * p.fridge.energy_on_wh + u_s * forecast.secondary_wh[0])
        load /= p.eta_inverter
        pv = float(forecast.pv_wh[0])
        available = pv + discharge_wh(
            float("inf"), obs.e_bat_wh, p.e_lo_wh, p.discharge_limit_wh, p.eta_discharge
        )
        if load > available:
            return Command(u_fr=0, u_s=0, charge=int(pv > 0), discharge=0)
        return Command(
            u_fr=self.wants_cooling, u_s=u_s, charge=int(pv > load), discharge=int(pv < load)
        )
