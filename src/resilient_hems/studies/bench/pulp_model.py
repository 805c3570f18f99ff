"""Comparison methods (b) and (c): the same MILP rebuilt from scratch in PuLP every step and
solved by HiGHS or CBC, each solution replayed through the controller model."""

from __future__ import annotations

import re
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from resilient_hems.control.mpc.milp import FEASIBLE, highs_status
from resilient_hems.control.mpc.problem import (
    ControllerModel,
    HorizonInputs,
)
from resilient_hems.messages import SolveStatus
from resilient_hems.studies.bench.environment import quiet_stdout
from resilient_hems.studies.bench.records import SolveRecord, replay


@dataclass
class PulpMILP:
    """The MPC's MILP as a PuLP problem, variables per step (see :func:`build_pulp_milp`)."""

    problem: Any
    u_fr: list[Any]
    u_s: list[Any]
    g_plus: list[Any]
    g_minus: list[Any]
    t_fr: list[Any]
    e_bat: list[Any]


def build_pulp_milp(model: ControllerModel, inp: HorizonInputs) -> PulpMILP:
    """The MILP of ``control.mpc.milp`` built from scratch in PuLP: same variables
    (u_fr, u_s binary; Gamma+, Gamma-, g, zeta, T, E, f), constraints and objective."""
    import pulp

    n, unit, w, tw = model.n, model.battery.charge_limit_wh, model.weights, model.time_weights
    bat = model.battery
    prob = pulp.LpProblem("hems_mpc", pulp.LpMinimize)
    # PuLP >= 3.3 attaches variables to the problem (direct LpVariable is deprecated)
    var = getattr(prob, "add_variable", pulp.LpVariable)
    pv = np.asarray(inp.pv_wh, dtype=float)[:n]
    sec = np.asarray(inp.secondary_wh, dtype=float)[:n]
    th = np.asarray(inp.t_house_c, dtype=float)[:n]
    g_minus_max = min(-model.gamma_min, model.battery.discharge_limit_wh / unit)
    u_fr = [var(f"u_fr_{k}", 0, 1, cat=pulp.LpInteger) for k in range(n)]
    u_s = [var(f"u_s_{k}", 0, 1 if sec[k] > 0 else 0, cat=pulp.LpInteger) for k in range(n)]
    gp = [var(f"gp_{k}", 0, model.gamma_max) for k in range(n)]
    gm = [var(f"gm_{k}", 0, g_minus_max) for k in range(n)]
    g = [var(f"g_{k}", 0, max(float(pv[k]), 0.0)) for k in range(n)]
    zeta = [var(f"zeta_{k}", 0) for k in range(n)]
    t = [var(f"t_{k}", model.t_lo_c) for k in range(n)]
    e = [var(f"e_{k}", model.battery.e_lo_wh, model.battery.e_hi_wh) for k in range(n)]
    f = [var(f"f_{k}", 0) for k in range(n)]
    terms = []
    for k in range(n):
        terms += [
            (zeta[k], w.zeta * tw[k]),
            (e[k], -w.battery),
            (gp[k], w.gamma),
            (gm[k], -w.gamma),
            (f[k], w.fast),
            (u_s[k], -w.secondary * tw[k]),
        ]
    prob += pulp.LpAffineExpression(terms)
    a, b, d = model.fridge.a, model.fridge.b_on_c, model.fridge.d
    for k in range(n):
        if k == 0:
            prob += t[0] - b * u_fr[0] == d * th[0] + a * inp.t_fr0_c, f"fridge_{k}"
            e_prev: Any = float(inp.e_bat0_wh)
        else:
            prob += t[k] - a * t[k - 1] - b * u_fr[k] == d * th[k], f"fridge_{k}"
            e_prev = e[k - 1]
        prob += (
            e[k] - e_prev - bat.eta_charge * unit * gp[k] + unit / bat.eta_discharge * gm[k]
            == 0,
            f"battery_{k}",
        )
        prob += (
            model.fridge.energy_on_wh / model.eta_inverter * u_fr[k]
            + sec[k] / model.eta_inverter * u_s[k]
            + unit * gp[k] - unit * gm[k] - g[k] == 0,
            f"energy_{k}",
        )
        prob += t[k] - zeta[k] <= model.t_hi_c, f"band_{k}"
        prob += f[k] - gp[k] >= -1.0, f"fast_{k}"
    return PulpMILP(prob, u_fr, u_s, gp, gm, t, e)


def _values(xs: list[Any]) -> np.ndarray:
    return np.array([np.nan if x.varValue is None else x.varValue for x in xs], dtype=float)


def solve_pulp(
    model: ControllerModel, inp: HorizonInputs, solver: str, time_limit_s: float,
    mip_rel_gap: float = 0.01, threads: int = 1,
) -> SolveRecord:
    """Build the PuLP model from scratch and solve it with ``solver`` ('highs' or 'cbc')."""
    import pulp

    t0 = time.perf_counter()
    pm = build_pulp_milp(model, inp)
    build_s = time.perf_counter() - t0
    rec: SolveRecord
    if solver == "highs":
        s = pulp.HiGHS(msg=False, gapRel=mip_rel_gap, timeLimit=time_limit_s, threads=threads)
        with quiet_stdout():
            pm.problem.solve(s)
        elapsed = time.perf_counter() - t0
        rec = _highs_record(pm, elapsed)
    elif solver == "cbc":
        with tempfile.TemporaryDirectory(prefix="hems_cbc_") as tmp:
            log = Path(tmp) / "cbc.log"
            with warnings.catch_warnings():  # PuLP 3.3 deprecates its bundled CBC
                warnings.simplefilter("ignore", DeprecationWarning)
                s = pulp.PULP_CBC_CMD(msg=False, timeLimit=time_limit_s, gapRel=mip_rel_gap,
                                      threads=threads, logPath=str(log))
            pm.problem.solve(s)
            elapsed = time.perf_counter() - t0
            text = log.read_text() if log.exists() else ""
        rec = _cbc_record(pm, elapsed, text)
    else:
        raise ValueError(f"solver must be 'highs' or 'cbc', got {solver!r}")
    rec.build_s = build_s
    if rec.status.has_plan and np.all(np.isfinite(_values(pm.u_fr))):
        gamma = _values(pm.g_plus) - _values(pm.g_minus)
        rec.objective, rec.feasible = replay(model, inp, _values(pm.u_fr), _values(pm.u_s),
                                             gamma)
    return rec


def _highs_record(pm: PulpMILP, elapsed: float) -> SolveRecord:
    h = pm.problem.solverModel
    info = h.getInfo()
    status = h.getModelStatus()
    has = info.primal_solution_status == FEASIBLE
    return SolveRecord(
        time_s=elapsed,
        status=highs_status(h, status),
        gap=float(info.mip_gap) if has else None,
        bound=float(info.mip_dual_bound),
        solver_objective=float(info.objective_function_value) if has else None,
    )


def _cbc_record(pm: PulpMILP, elapsed: float, log: str) -> SolveRecord:
    import pulp

    result = re.search(r"Result - (.+)", log)
    text = result.group(1).strip() if result else ""
    has = pm.problem.sol_status in (pulp.LpSolutionOptimal, pulp.LpSolutionIntegerFeasible)
    if text.startswith("Optimal"):
        label = SolveStatus.OPTIMAL
    elif "time" in text.lower():
        label = SolveStatus.TIME_LIMIT
    elif "infeasible" in text.lower():
        label = SolveStatus.INFEASIBLE
    else:
        label = SolveStatus.OTHER

    def number(pattern: str) -> float | None:
        found = re.search(pattern + r"\s*(-?[0-9.eE+-]+|inf|-inf)", log)
        try:
            return float(found.group(1)) if found else None
        except ValueError:
            return None

    obj = number(r"Objective value:")
    bound = number(r"Lower bound:")
    gap = number(r"Gap:")
    if label is SolveStatus.OPTIMAL and gap is None:
        gap = 0.0 if bound is None or obj is None else abs(obj - bound) / max(abs(obj), 1e-9)
    return SolveRecord(time_s=elapsed, status=label, gap=gap, bound=bound,
                       solver_objective=obj if has else None)
