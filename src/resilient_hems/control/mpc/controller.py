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

from resilient_hems.control.baseline import BaselineController
from resilient_hems.control.mpc.problem import ControllerModel, HorizonInputs, Plan, simulate_model
from resilient_hems.messages import (
    Command,
    Decision,
    DecisionSource,
    Forecast,
    Observation,
    SolveStatus,
)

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
    if not plan.status.has_plan or not np.all(np.isfinite(plan.u_fr)):
        return False
    *_, ok = simulate_model(model, inp, plan.u_fr, plan.u_s, plan.gamma > 1.0)
    return bool(ok[0])


def failed_plan(n: int, status: SolveStatus, detail: str = "") -> Plan:
    """A plan that carries no decisions, only why there are none."""
    nan = np.full(n, np.nan)
    return Plan(nan, nan, nan, nan, nan, float("nan"), status=status, gap=float("inf"),
                status_detail=detail)


@dataclass
class MPCController:
    """MPC with a solver callback (MILP or DP) and a fixed fallback chain:
    fresh plan -> the previous plan shifted by the steps since it was made (while it is
    younger than ``max_plan_age_steps`` and its next step is feasible from the measured
    state) -> the baseline rule. Every decision records which of them it came from."""

    model: ControllerModel
    solve: Solve
    fallback: BaselineController
    fast_factor: float = 2.0
    max_plan_age_steps: int = 6
    name: str = "mpc"
    last_plan: Plan | None = None
    plan_age: int = 0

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
        try:
            plan = self.solve(inp)
        except Exception as err:  # a crashing solver must not leave the house uncontrolled
            plan = failed_plan(n, SolveStatus.ERROR, f"{type(err).__name__}: {err}")
        # the fallback's thermostat follows the fridge either way, so a switch is seamless
        fallback = self.fallback.decide(obs, forecast)
        common = {"solve_time_s": plan.solve_time_s, "status": plan.status, "gap": plan.gap,
                  "status_detail": plan.status_detail}
        if plan_is_usable(self.model, inp, plan):
            self.last_plan, self.plan_age = plan, 0
            first = (plan.u_fr[0], plan.u_s[0], plan.gamma[0])
            return Decision(
                command=gamma_to_command(*first, self.fast_factor),
                source=DecisionSource.MPC,
                objective=plan.objective,
                **common,
            )
        self.plan_age += 1
        shifted = self._shifted_previous(inp)
        if shifted is not None:
            return Decision(command=shifted, source=DecisionSource.PREVIOUS_PLAN, **common)
        return Decision(command=fallback.command, source=DecisionSource.FALLBACK, **common)

    def _shifted_previous(self, inp: HorizonInputs) -> Command | None:
        plan, age = self.last_plan, self.plan_age
        if plan is None or age >= min(self.max_plan_age_steps, self.model.n):
            return None
        u_fr, u_s, gamma = plan.u_fr[age:], plan.u_s[age:], plan.gamma[age:]
        # u_s may only be on where there is demand now
        u_s = u_s * (inp.secondary_wh[: len(u_s)] > 0)
        *_, ok = simulate_model(self.model, inp, u_fr[:1], u_s[:1], gamma[:1] > 1.0)
        if not ok[0]:
            return None
        return gamma_to_command(u_fr[0], u_s[0], gamma[0], self.fast_factor)
