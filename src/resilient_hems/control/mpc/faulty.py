"""Solver faults: a solve that returns no plan (as after a time-out) at a configured rate,
so the MPC's fallback chain can be exercised. ``make_controller`` wraps the solve with it
when ``faults.solver_failure_rate`` > 0."""

from __future__ import annotations

from resilient_hems.config import FaultConfig
from resilient_hems.control.mpc.controller import Solve, failed_plan
from resilient_hems.control.mpc.problem import HorizonInputs, Plan
from resilient_hems.fault_streams import SOLVER, fault_stream
from resilient_hems.messages import SolveStatus


def failing(solve: Solve, cfg: FaultConfig) -> Solve:
    """``solve`` that, at ``cfg.solver_failure_rate``, returns no plan."""
    rng = fault_stream(cfg, SOLVER)

    def maybe_fail(inputs: HorizonInputs) -> Plan:
        if rng.random() < cfg.solver_failure_rate:
            return failed_plan(len(inputs.pv_wh), SolveStatus.INJECTED_FAILURE)
        return solve(inputs)

    return maybe_fail
