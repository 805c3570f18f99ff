"""The MPC's MILP (paper eqs. (3)-(12)) on HiGHS, built once as sparse arrays and updated
in place between steps: only column bounds (PV potential, secondary availability), row
right-hand sides (measured state, house temperature) and the secondary-load coefficients
change from one step to the next.

Gamma is split into its charging and discharging parts, ``Gamma = Gamma+ - Gamma-``; for
the paper's model (all efficiencies 1) this is the same problem (any split of a Gamma has
the same energy, battery and cost), and it lets the loss-aware model charge at ``eta_c``
and discharge at ``1/eta_dc``. A fast-charge variable ``f >= Gamma+ - 1`` carries the
priority weights' gentle-charging term (zero weight in the paper's objective).
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass

import highspy
import numpy as np
import scipy.sparse as sp

from resilient_hems.control.mpc.problem import (
    ControllerModel,
    HorizonInputs,
    Plan,
    objective,
    simulate_model,
)
from resilient_hems.messages import SolveStatus

# column layout of one step's block
U_FR, U_S, G_PLUS, G_MINUS, PV, ZETA, T_FR, E_BAT, FAST = range(9)
N_COLS = 9
# row layout of one step's block
R_FRIDGE, R_BATTERY, R_ENERGY, R_BAND, R_FAST = range(5)
N_ROWS = 5

INF = highspy.kHighsInf
FEASIBLE = highspy.SolutionStatus.kSolutionStatusFeasible


@dataclass(frozen=True)
class MILPOptions:
    """Solver settings: relative gap, time limit [s], threads, and the MIP start rule."""

    mip_rel_gap: float = 0.01
    time_limit_s: float = 10.0
    threads: int = 1
    random_seed: int = 0


def quiet_highs() -> highspy.Highs:
    """A HiGHS instance that printed nothing: 1.16 writes its banner to fd 1 on creation,
    before any option can be set, which would corrupt a CLI's table or JSON output."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
            h = highspy.Highs()
            h.setOptionValue("output_flag", False)
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    return h


class MILPSolver:
    """One HiGHS model for a whole run; :meth:`solve` updates it for each horizon."""

    def __init__(self, model: ControllerModel, options: MILPOptions = MILPOptions()):
        self.model = model
        self.options = options
        self.highs = quiet_highs()
        self._configure()
        t0 = time.perf_counter()
        self._build()
        self.build_time_s = time.perf_counter() - t0

    def _configure(self) -> None:
        h, o = self.highs, self.options
        h.setOptionValue("output_flag", False)
        h.setOptionValue("mip_rel_gap", o.mip_rel_gap)
        h.setOptionValue("time_limit", o.time_limit_s)
        h.setOptionValue("threads", o.threads)
        h.setOptionValue("random_seed", o.random_seed)

    def col(self, k: int, var: int) -> int:
        return k * N_COLS + var

    def row(self, k: int, r: int) -> int:
        return k * N_ROWS + r

    def _build(self) -> None:
        m = self.model
        n = m.n
        unit = m.battery.charge_limit_wh
        tw = m.time_weights
        w = m.weights
        cost = np.zeros(n * N_COLS)
        lower = np.zeros(n * N_COLS)
        upper = np.zeros(n * N_COLS)
        rows, cols, vals = [], [], []
        row_lo = np.zeros(n * N_ROWS)
        row_hi = np.zeros(n * N_ROWS)

        def put(k: int, r: int, k_var: int, var: int, value: float) -> None:
            rows.append(self.row(k, r))
            cols.append(self.col(k_var, var))
            vals.append(value)

        for k in range(n):
            c = self.col(k, 0)
            cost[c + ZETA] = w.zeta * tw[k]
            cost[c + E_BAT] = -w.battery
            cost[c + G_PLUS] = w.gamma
            cost[c + G_MINUS] = -w.gamma
            cost[c + FAST] = w.fast
            cost[c + U_S] = -w.secondary * tw[k]
            upper[c + U_FR] = 1.0
            upper[c + U_S] = 1.0
            upper[c + G_PLUS] = m.gamma_max
            upper[c + G_MINUS] = min(-m.gamma_min, m.battery.discharge_limit_wh / unit)
            upper[c + PV] = 0.0
            upper[c + ZETA] = INF
            lower[c + T_FR] = m.t_lo_c
            upper[c + T_FR] = INF
            lower[c + E_BAT] = m.battery.e_lo_wh
            upper[c + E_BAT] = m.battery.e_hi_wh
            upper[c + FAST] = INF
            # fridge: T(k+1) - a T(k) - b u_fr(k) = d T_house(k)  (+ a T0 at k = 0)
            put(k, R_FRIDGE, k, T_FR, 1.0)
            put(k, R_FRIDGE, k, U_FR, -m.fridge.b_on_c)
            # battery: E(k+1) - E(k) - eta_c E_c Gamma+ + E_c/eta_dc Gamma- = 0  (E0 at k = 0)
            put(k, R_BATTERY, k, E_BAT, 1.0)
            put(k, R_BATTERY, k, G_PLUS, -m.battery.eta_charge * unit)
            put(k, R_BATTERY, k, G_MINUS, unit / m.battery.eta_discharge)
            if k > 0:
                put(k, R_FRIDGE, k - 1, T_FR, -m.fridge.a)
                put(k, R_BATTERY, k - 1, E_BAT, -1.0)
            # energy: (E_fr u_fr + E_s u_s)/eta_inv + E_c Gamma+ - E_c Gamma- - g = 0
            put(k, R_ENERGY, k, U_FR, m.fridge.energy_on_wh / m.eta_inverter)
            put(k, R_ENERGY, k, U_S, 1.0)  # set per step to E_s(k)/eta_inv
            put(k, R_ENERGY, k, G_PLUS, unit)
            put(k, R_ENERGY, k, G_MINUS, -unit)
            put(k, R_ENERGY, k, PV, -1.0)
            # band: T(k+1) - zeta(k) <= t_hi
            put(k, R_BAND, k, T_FR, 1.0)
            put(k, R_BAND, k, ZETA, -1.0)
            row_lo[self.row(k, R_BAND)] = -INF
            row_hi[self.row(k, R_BAND)] = m.t_hi_c
            # fast: f - Gamma+ >= -1
            put(k, R_FAST, k, FAST, 1.0)
            put(k, R_FAST, k, G_PLUS, -1.0)
            row_lo[self.row(k, R_FAST)] = -1.0
            row_hi[self.row(k, R_FAST)] = INF

        a = sp.csc_matrix((vals, (rows, cols)), shape=(n * N_ROWS, n * N_COLS))
        lp = highspy.HighsLp()
        lp.num_col_ = n * N_COLS
        lp.num_row_ = n * N_ROWS
        lp.col_cost_ = cost
        lp.col_lower_ = lower
        lp.col_upper_ = upper
        lp.row_lower_ = row_lo
        lp.row_upper_ = row_hi
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = a.indptr
        lp.a_matrix_.index_ = a.indices
        lp.a_matrix_.value_ = a.data
        integrality = np.full(n * N_COLS, highspy.HighsVarType.kContinuous)
        integrality[U_FR::N_COLS] = highspy.HighsVarType.kInteger
        integrality[U_S::N_COLS] = highspy.HighsVarType.kInteger
        lp.integrality_ = list(integrality)
        self.highs.passModel(lp)
        self._lower = lower
        self._upper = upper
        self._row_lo = row_lo
        self._row_hi = row_hi

    def _update(self, inp: HorizonInputs) -> None:
        m, h, n = self.model, self.highs, self.model.n
        upper = self._upper.copy()
        # g in [0, G] for PV that may be spilt; a net available energy below zero (an
        # always-on load at night, controller.MPCController.net_available_wh) is a draw
        # that cannot be spilt: g = G exactly
        upper[PV::N_COLS] = inp.pv_wh
        lower = self._lower.copy()
        lower[PV::N_COLS] = np.minimum(inp.pv_wh, 0.0)
        upper[U_S::N_COLS] = (inp.secondary_wh > 0).astype(float)
        idx = np.arange(n * N_COLS, dtype=np.int32)
        h.changeColsBounds(n * N_COLS, idx, lower, upper)
        lo, hi = self._row_lo.copy(), self._row_hi.copy()
        fridge_rhs = m.fridge.d * inp.t_house_c
        fridge_rhs[0] += m.fridge.a * inp.t_fr0_c
        lo[R_FRIDGE::N_ROWS] = hi[R_FRIDGE::N_ROWS] = fridge_rhs
        battery_rhs = np.zeros(n)
        battery_rhs[0] = inp.e_bat0_wh
        lo[R_BATTERY::N_ROWS] = hi[R_BATTERY::N_ROWS] = battery_rhs
        ridx = np.arange(n * N_ROWS, dtype=np.int32)
        h.changeRowsBounds(n * N_ROWS, ridx, lo, hi)
        coeff = inp.secondary_wh / m.eta_inverter
        for k in range(n):
            h.changeCoeff(self.row(k, R_ENERGY), self.col(k, U_S), float(coeff[k]))

    def solve(self, inp: HorizonInputs, start: Plan | None = None) -> Plan:
        """Solve one horizon; ``start`` (if given and feasible) seeds HiGHS as a MIP start."""
        t0 = time.perf_counter()
        self._update(inp)
        h = self.highs
        if start is not None:
            self._set_start(inp, start)
        h.run()
        status = h.getModelStatus()
        info = h.getInfo()
        elapsed = time.perf_counter() - t0
        has_incumbent = info.primal_solution_status == FEASIBLE
        label = highs_status(h, status)
        if not has_incumbent:
            return _empty_plan(self.model.n, label if label is not SolveStatus.OPTIMAL
                               else SolveStatus.NO_SOLUTION, elapsed, h.modelStatusToString(status))
        x = np.asarray(h.getSolution().col_value).reshape(self.model.n, N_COLS)
        u_fr = np.round(x[:, U_FR])
        u_s = np.round(x[:, U_S])
        gamma = x[:, G_PLUS] - x[:, G_MINUS]
        plan = Plan(
            u_fr=u_fr,
            u_s=u_s,
            gamma=gamma,
            t_fr_c=x[:, T_FR],
            e_bat_wh=x[:, E_BAT],
            objective=objective(self.model, u_s, gamma, x[:, T_FR], x[:, E_BAT]),
            status=label,
            status_detail=h.modelStatusToString(status) if label is SolveStatus.OTHER else "",
            gap=float(info.mip_gap),
            solve_time_s=elapsed,
            info={
                "dual_bound": float(info.mip_dual_bound),
                "nodes": float(info.mip_node_count),
                "highs_objective": float(info.objective_function_value),
            },
        )
        return plan

    def _set_start(self, inp: HorizonInputs, start: Plan) -> None:
        m = self.model
        gamma, t, e, ok = simulate_model(m, inp, start.u_fr, start.u_s, start.gamma > 1.0)
        if not ok.all():
            return
        x = np.zeros((m.n, N_COLS))
        x[:, U_FR] = start.u_fr
        x[:, U_S] = start.u_s
        x[:, G_PLUS] = np.maximum(gamma, 0.0)
        x[:, G_MINUS] = np.maximum(-gamma, 0.0)
        load = (start.u_fr * m.fridge.energy_on_wh + start.u_s * inp.secondary_wh) / m.eta_inverter
        x[:, PV] = load + m.battery.charge_limit_wh * gamma
        x[:, ZETA] = np.maximum(t - m.t_hi_c, 0.0)
        x[:, T_FR] = t
        x[:, E_BAT] = e
        x[:, FAST] = np.maximum(x[:, G_PLUS] - 1.0, 0.0)
        sol = highspy.HighsSolution()
        sol.col_value = list(x.ravel())
        sol.value_valid = True
        self.highs.setSolution(sol)


def highs_status(h: highspy.Highs, status: highspy.HighsModelStatus) -> SolveStatus:
    """HiGHS's model status in the loop's terms (anything else is OTHER, HiGHS's words kept
    as the plan's detail)."""
    return {
        highspy.HighsModelStatus.kOptimal: SolveStatus.OPTIMAL,
        highspy.HighsModelStatus.kTimeLimit: SolveStatus.TIME_LIMIT,
        highspy.HighsModelStatus.kInfeasible: SolveStatus.INFEASIBLE,
    }.get(status, SolveStatus.OTHER)


def _empty_plan(n: int, status: SolveStatus, elapsed: float, highs_text: str) -> Plan:
    nan = np.full(n, np.nan)
    return Plan(nan, nan, nan, nan, nan, float("nan"), status=status, gap=float("inf"),
                solve_time_s=elapsed,
                status_detail=highs_text if status is SolveStatus.OTHER else "")
