"""The paper's rule-based baseline (section III-C): a dead-band thermostat and a charge
controller with normal charging only; the loads are energised only when PV plus the
battery can cover the combined demand of the step.

Beyond the paper: the supply it counts is the step's PV plus the grid the forecast expects
in it (``Forecast.grid_wh``: under a storm watch, the grid still up), and the always-on load
(``always_on_wh``, ``[loads] always_on_w``) is part of the combined demand, since the plant
serves it before anything else.
"""

from __future__ import annotations

from dataclasses import dataclass

from resilient_hems.control.mpc.problem import ControllerModel
from resilient_hems.messages import Command, Decision, DecisionSource, Forecast, Observation
from resilient_hems.models.battery import discharge_wh


def thermostat(t_fr_c: float, was_on: int, t_low_c: float, t_high_c: float) -> int:
    """Dead-band rule: on at or above the upper limit, off at or below the lower one
    (else as it was, ``was_on``). The one dead band of the package: the baseline's, the
    simulated house's own thermostat when its command has expired (``sim.plant``), and the
    safe default's when it has no house temperature to look ahead with
    (``control.supervisor``)."""
    if t_fr_c >= t_high_c:
        return 1
    if t_fr_c <= t_low_c:
        return 0
    return was_on


@dataclass
class BaselineController:
    """Thermostat + charge controller. Keeps the thermostat's latch between steps.

    It judges what the battery can deliver with the controller's model of the house (the
    plant's truth is not the controller's to read); the thermostat's band is the model's.
    ``charges_when_shed``: PV charges the battery in a step whose loads are all shed (the
    paper's rule as printed; REPRODUCTION.md, interpretation 12). ``always_on_wh``: the
    always-on AC load a step [Wh] (module docstring)."""

    model: ControllerModel
    name: str = "baseline"
    wants_cooling: int = 0
    charges_when_shed: bool = True
    always_on_wh: float = 0.0

    def decide(self, obs: Observation, forecast: Forecast) -> Decision:
        m = self.model
        self.wants_cooling = thermostat(obs.t_fr_c, self.wants_cooling, m.t_lo_c, m.t_hi_c)
        return Decision(command=self.command(obs, forecast), source=DecisionSource.BASELINE)

    def command(self, obs: Observation, forecast: Forecast) -> Command:
        """This step's command from the current latch (no state change)."""
        m, b = self.model, self.model.battery
        u_s = int(forecast.secondary_wh[0] > 0)
        load = (self.wants_cooling * m.fridge.energy_on_wh + u_s * forecast.secondary_wh[0]
                + self.always_on_wh)
        load /= m.eta_inverter
        grid = 0.0 if forecast.grid_wh is None else float(forecast.grid_wh[0])
        pv = float(forecast.pv_wh[0]) + grid  # the supply, PV and grid alike
        available = pv + discharge_wh(
            float("inf"), obs.e_bat_wh, b.e_lo_wh, b.discharge_limit_wh, b.eta_discharge
        )
        if load > available:
            return Command(u_fr=0, u_s=0, charge=int(pv > 0 and self.charges_when_shed),
                           discharge=0)
        return Command(
            u_fr=self.wants_cooling, u_s=u_s, charge=int(pv > load), discharge=int(pv < load)
        )
