"""``solver = "hybrid"``: the dynamic programme finds a near-optimal plan (about 45 ms, cold),
HiGHS takes it as a MIP start and proves (or improves it to) the relative gap.

Why: HiGHS alone struggles on the primal side with priority weights (incumbents far from
its bound after seconds), while the DP's plan is typically within a fraction of a percent
of HiGHS's own dual bound, so the proof usually closes at the root node. The returned plan
is HiGHS's incumbent, never worse than the DP plan it started from; when HiGHS cannot
prove the gap in its time limit the plan is still the best incumbent, labelled
``time_limit`` with the gap it reached.

The incumbent's continuous part is then polished: within a 1 % gap HiGHS may leave PV
unstored (the battery term is tiny under priority weights), so its on/off decisions are
replayed with the battery taking the whole surplus, which is never worse in the objective.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from resilient_hems.control.mpc.dp import solve_dp
from resilient_hems.control.mpc.milp import MILPSolver
from resilient_hems.control.mpc.problem import (
    ControllerModel,
    HorizonInputs,
    Plan,
    objective,
    simulate_model,
)
from resilient_hems.messages import SolveStatus


def solve_hybrid(model: ControllerModel, milp: MILPSolver, inputs: HorizonInputs) -> Plan:
    """DP plan -> MIP start -> HiGHS; returns the better of the two with HiGHS's gap."""
    t0 = time.perf_counter()
    start = solve_dp(model, inputs)
    plan = milp.solve(inputs, start=start if start.status is SolveStatus.OPTIMAL else None)
    if np.all(np.isfinite(plan.u_fr)):
        plan = _polished(model, inputs, plan)
    if not plan.objective <= start.objective:
        plan = start if start.status is SolveStatus.OPTIMAL else plan
    plan.info["dp_objective"] = start.objective
    plan.info["dp_time_s"] = start.solve_time_s
    plan.solve_time_s = time.perf_counter() - t0
    return plan


def _polished(model: ControllerModel, inputs: HorizonInputs, plan: Plan) -> Plan:
    gamma, t, e, ok = simulate_model(model, inputs, plan.u_fr, plan.u_s, plan.gamma > 1.0)
    if not ok.all():
        return plan
    value = objective(model, plan.u_s, gamma, t, e)
    if value > plan.objective:
        return plan
    return replace(plan, gamma=gamma, t_fr_c=t, e_bat_wh=e, objective=value)
