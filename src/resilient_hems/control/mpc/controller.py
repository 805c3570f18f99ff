"""Receding-horizon MPC: solve the horizon problem, gate on the solve status, apply the
first step (paper section III-B.1), fall back to the baseline rule when no usable plan
exists.

A plan is used when it is optimal within the gap, or when the time limit stopped the
solver with an incumbent that passes an independent check against the controller model
(hard limits respected when the decisions are replayed). Otherwise the step takes the
baseline's command and the fallback is counted in the decision's ``source``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from resilient_hems.control.base import Decision, Forecast, Observation
from resilient_hems.control.baseline import BaselineController
from resilient_hems.control.mpc.problem import ControllerModel, HorizonInputs, Plan, simulate_model
from resilient_hems.sim.plant import Command

Solve = Callable[[HorizonInputs], Plan]


def gamma_to_command(u_fr: float, u_s: float, gamma: float, fast_factor: float) -> Command:
    """Map the first step of a plan to the plant (paper section III-B.1): c, d and x_bat."""
    return Command(
        u_fr=int(u_fr > 0.5),
        u_s=int(u_s > 0.5),
        charge=int(gamma > 0),
        discharge=int(gamma < 0),
        rate=fast_factor if gamma > 1.0 else 1.0,
    )


def plan_is_usable(model: ControllerModel, inp: HorizonInputs, plan: Plan) -> bool:
    """Replay the plan's decisions through the controller model and check the hard limits."""
    if plan.status not in ("optimal", "time_limit") or not np.all(np.isfinite(plan.u_fr)):
        return False
    *_, ok = simulate_model(model, inp, plan.u_fr, plan.u_s, plan.gamma > 1.0)
    return bool(ok[0])


@dataclass
class MPCController:
    """MPC with a solver callback (MILP or DP) and the baseline as its fallback."""

    model: ControllerModel
    solve: Solve
    fallback: BaselineController
    fast_factor: float = 2.0
    name: str = "mpc"
    last_plan: Plan | None = None

    def decide(self, obs: Observation, forecast: Forecast) -> Decision:
        n = self.model.n
        if len(forecast) < n:
            raise ValueError(f"forecast has {len(forecast)} steps; the horizon needs {n}")
        inp = HorizonInputs(
            t_fr0_c=obs.t_fr_c,
            e_bat0_wh=obs.e_bat_wh,
            pv_wh=forecast.pv_wh[:n],
            t_house_c=forecast.t_house_c[:n],
            secondary_wh=forecast.secondary_wh[:n],
        )
        plan = self.solve(inp)
        # the fallback's thermostat follows the fridge either way, so a switch is seamless
        fallback = self.fallback.decide(obs, forecast)
        extra = {"objective_bound": plan.info.get("dual_bound", float("nan"))}
        if plan_is_usable(self.model, inp, plan):
            self.last_plan = plan
            return Decision(
                command=gamma_to_command(plan.u_fr[0], plan.u_s[0], plan.gamma[0],
                                         self.fast_factor),
                source=self.name,
                solve_time_s=plan.solve_time_s,
                status=plan.status,
                gap=plan.gap,
                objective=plan.objective,
                extra=extra,
            )
        return Decision(
            command=fallback.command,
            source="fallback",
            solve_time_s=plan.solve_time_s,
            status=plan.status,
            gap=plan.gap,
            extra=extra,
        )
