"""A plan's secondary schedule and charge modes re-solved on a fine battery grid, with its
compressor schedule fixed.

Why: the two-dimensional DP (``dp``) interpolates its value function in the fridge
temperature as well as in the battery energy, and where the energy at which the battery can
just carry one more secondary step through the night depends on the temperature, that cliff
is smeared over a whole temperature cell: the plan may then serve one step early in the
horizon where the optimum skips it to serve two later ones (the worst solve of the bench
week, 1.2 % above the best J, was of this kind). With the compressor schedule fixed the
fridge trajectory, its slack and its energy are fixed too, so what is left is a
one-dimensional problem in E that a fine grid (0.25 Wh) solves in a few milliseconds,
cliffs included to within a grid cell.

Method: backward value iteration over per-stage windows of E (a tube around the plan's
battery path, the same windows as the DP's tube pass) with linear interpolation, using the
DP's actions that share the plan's compressor decision; a charge clipped at ``e_hi`` lands
on ``e_hi`` with its Gamma recomputed. Then a forward pass from the measured energy picks,
at each step, the action minimising stage cost + interpolated value at the exact successor,
and the result is replayed by ``simulate_model``. The refined plan replaces the DP's only
if it is feasible and its exact J is lower, so refinement never makes a plan worse.

The passes run as compiled loops (``dpkernels.backward_1d`` / ``forward_1d``) or, with
``kernel = "numpy"``, as the numpy slicing below; both compute the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from resilient_hems.control.mpc.dpcore import (
    BIG,
    EDGE,
    SNAP_1D,
    Action,
    ActionTable,
    compiled,
    lerp,
    model_params,
    replay,
    shift,
    successor,
)
from resilient_hems.control.mpc.problem import (
    ControllerModel,
    HorizonInputs,
    Plan,
    objective,
)
from resilient_hems.messages import SolveStatus


@dataclass(frozen=True)
class RefineGrid:
    """Battery grid of the refinement: spacing ``e_step_wh`` in a tube of
    +- ``half_width_wh`` around the plan's battery path."""

    e_step_wh: float = 0.25
    half_width_wh: float = 300.0

    def __post_init__(self) -> None:
        for name in ("e_step_wh", "half_width_wh"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RefineGrid.{name} must be positive, got {getattr(self, name)}")


DEFAULT_REFINE = RefineGrid()


def refine_secondary(model: ControllerModel, inputs: HorizonInputs, plan: Plan,
                     table: ActionTable, lo: np.ndarray, hi: np.ndarray, step_wh: float,
                     cells: int, kernel: str = "numba") -> Plan | None:
    """The best plan with ``plan``'s compressor schedule on the given E windows (stage k
    holds global columns lo[k]..hi[k] of the grid e_lo + step_wh * c, c = 0..cells), or
    None if it is not strictly better than ``plan`` in exact J; ``table`` holds the DP's
    actions of every stage."""
    n = model.n
    u_fr = np.asarray(plan.u_fr).round().astype(np.int64)
    if kernel == "numpy":
        acts = [[a for a in table.stage(k) if a.u_fr == u_fr[k]] for k in range(n)]
        if any(not stage for stage in acts):
            return None
        values = _backward(model, acts, lo, hi, step_wh, cells)
        u_s, fast = _forward(model, inputs, acts, values, lo, step_wh)
    else:
        u_s, fast = compiled_passes(model, inputs, table, lo, hi, step_wh, cells, u_fr)
    if u_s is None:
        return None
    gamma, t_fr, e_bat, ok = replay(kernel)(model, inputs, plan.u_fr, u_s, fast)
    if not ok.all():
        return None
    value = objective(model, u_s, gamma, t_fr, e_bat)
    if not value < plan.objective - 1e-9 * max(1.0, abs(plan.objective)):
        return None
    return Plan(u_fr=np.asarray(plan.u_fr, dtype=float).copy(), u_s=u_s, gamma=gamma,
                t_fr_c=t_fr, e_bat_wh=e_bat, objective=value, status=SolveStatus.OPTIMAL)


def compiled_passes(model: ControllerModel, inputs: HorizonInputs, tab: ActionTable,
                    lo: np.ndarray, hi: np.ndarray, he: float, cells: int,
                    u_fr: np.ndarray | None = None) -> tuple[np.ndarray | None, np.ndarray]:
    """Both passes in the kernels with compressor schedule ``u_fr`` (default: off): (u_s,
    fast), u_s None where the numpy path gives up."""
    n = model.n
    u_fr = np.zeros(n, dtype=np.int64) if u_fr is None else u_fr
    lo, hi = lo.astype(np.int64), hi.astype(np.int64)
    base = np.zeros(n + 2, dtype=np.int64)
    base[1:] = np.cumsum(hi - lo + 1)
    vals = np.empty(int(base[-1]))
    kern, par = compiled(), model_params(model)
    u_s = np.zeros(n)
    fast = np.zeros(n, dtype=bool)
    if not kern.backward_1d(tab.start, tab.u_fr, tab.u_s, tab.delta, tab.cost, u_fr, lo, hi,
                            he, cells, par, SNAP_1D, base, vals):
        return None, fast
    if not kern.forward_1d(float(inputs.e_bat0_wh), tab.start, tab.u_fr, tab.u_s, tab.fast,
                           tab.net, tab.cap, tab.cost, u_fr, lo, hi, he, base, vals, par,
                           u_s, fast):
        return None, fast
    return u_s, fast


def _backward(model: ControllerModel, acts: list[list[Action]], lo: np.ndarray,
              hi: np.ndarray, he: float, cells: int) -> list[np.ndarray]:
    """V_k on every stage's window: the cost of steps k..N-1 from E (exact stage costs,
    value at the successor interpolated); cells outside a window are infeasible."""
    n, w = model.n, model.weights
    unit, eta_c = model.battery.charge_limit_wh, model.battery.eta_charge
    nodes = model.battery.e_lo_wh + he * np.arange(cells + 1)
    gamma_clip = (model.battery.e_hi_wh - nodes) / (eta_c * unit)
    clip_base = (w.gamma * gamma_clip + w.fast * np.maximum(gamma_clip - 1.0, 0.0)
                 - w.battery * (model.battery.e_hi_wh - nodes))
    values: list[np.ndarray] = [np.empty(0)] * (n + 1)
    values[n] = np.zeros(hi[n] - lo[n] + 1)
    for k in range(n - 1, -1, -1):
        vn = values[k + 1]
        dvn = vn[1:] - vn[:-1]
        wk, wn = hi[k] - lo[k] + 1, len(vn)
        dm = int(lo[k] - lo[k + 1])
        best = np.full(wk, BIG)
        tmp = np.empty(wk)
        top_local = cells - lo[k + 1] if hi[k + 1] == cells else None
        for a in acts[k]:
            delta, cost = a.delta, a.cost
            sh = shift(delta, he, dm, wk, wn, SNAP_1D)
            mm, f, j0, j1 = sh.whole, sh.frac, sh.first, sh.stop
            if j1 > j0:
                seg = tmp[:j1 - j0]
                if f > 0.0:
                    np.multiply(dvn[j0 + mm:j1 + mm], f, out=seg)
                    seg += vn[j0 + mm:j1 + mm]
                else:
                    seg[:] = vn[j0 + mm:j1 + mm]
                seg += cost - w.battery * delta  # -battery_w E' less the -battery_w E added below
                np.minimum(best[j0:j1], seg, out=best[j0:j1])
            if sh.cells > 0.0 and top_local is not None:  # clipped charges land on e_hi
                jc = max(math.ceil(cells - sh.cells - 1e-12), int(lo[k]))
                if jc <= hi[k]:
                    q = clip_base[jc:hi[k] + 1] + (vn[top_local] - w.secondary * (n - k) * a.u_s)
                    blk = best[jc - lo[k]:]
                    np.minimum(blk, q, out=blk)
        best -= w.battery * nodes[lo[k]:hi[k] + 1]
        values[k] = best
    return values


def _forward(model: ControllerModel, inputs: HorizonInputs, acts: list[list[Action]],
             values: list[np.ndarray], lo: np.ndarray, he: float
             ) -> tuple[np.ndarray | None, np.ndarray]:
    n, w, e_lo = model.n, model.weights, model.battery.e_lo_wh
    u_s = np.zeros(n)
    fast = np.zeros(n, dtype=bool)
    e_cur = float(inputs.e_bat0_wh)
    for k in range(n):
        vn = values[k + 1]
        best, choice, e_next = BIG, None, e_cur
        for a in acts[k]:
            en, cost, short = successor(model, a, e_cur, k)
            if short > 0.0:
                continue
            total = cost - w.battery * en + _interp(vn, (en - e_lo) / he - lo[k + 1])
            if total < best:
                best, choice, e_next = total, a, en
        if choice is None or best >= BIG / 2:
            return None, fast
        u_s[k], fast[k] = choice.u_s, choice.fast
        e_cur = e_next
    return u_s, fast


def _interp(v: np.ndarray, x: float) -> float:
    last = len(v) - 1
    if x < -EDGE or x > last + EDGE or last < 1:
        return BIG
    j = min(max(math.floor(x), 0), last - 1)
    f = min(max(x - j, 0.0), 1.0)
    return lerp(float(v[j]), float(v[j + 1]), f)
