"""The MPC problem solved by dynamic programming on a (fridge temperature, battery energy) grid.

Same decisions and objective as the MILP (see ``problem``): at each step k the actions are
``u_fr`` in {0, 1}, ``u_s`` in {0, 1} (0 where there is no secondary demand) and a charge
mode in {normal, fast} (only distinct when the PV surplus exceeds the normal cap). Given an
action the battery flow follows ``simulate_model``: a surplus charges the battery up to the
mode's cap and never past ``e_hi``, a deficit is drawn from the battery. Storing usable PV
rather than spilling it is never worse when ``gamma_w <= battery_w * eta_charge * E_c``: a
stored Wh costs ``gamma_w / E_c`` and is worth at least ``battery_w * eta_charge`` in the
next state (and never less later, since energy in the battery only widens the choices);
``solve_dp`` checks this condition.

Stage cost of an action at step k that lands in (T', E')::

    zeta_w (N-k) max(T' - t_hi, 0) - battery_w E' + gamma_w Gamma
        + fast_w max(Gamma - 1, 0) - secondary_w (N-k) u_s

with T' < t_lo, E' < e_lo, Gamma < gamma_min or a discharge above the cap infeasible, and
terminal value 0. Summed over the horizon this is exactly ``objective``.

Method
------
Backward value iteration over the grid with bilinear interpolation of V_{k+1}, then a
forward pass from the measured (continuous) state that picks, at each step, the action
minimising stage cost + interpolated V_{k+1} at the *exact* successor; the plan is then
rolled out by ``simulate_model``, so its trajectory is the model's, not the grid's.

What the grid stores at stage k (k >= 1) is

    S_k(T, E) = V_k(T, E) - battery_w E + zeta_w (N-k+1) max(T - t_hi, 0) - O_k,

i.e. the value plus the two stage-cost terms that depend only on the landing state, so the
cost of an action is a scalar (except where a charge is clipped at ``e_hi``), and minus a
per-stage constant O_k (the secondary rewards still to come) that keeps the numbers small
near good trajectories, so float32 resolves the tiny battery weights. Both added terms are
interpolated exactly: -battery_w E is linear in E, and the slack is linear between T nodes
because t_hi is a node.

Accuracy: the plan is scored exactly, and it is optimal except where interpolating V_{k+1}
between nodes misranks two actions. That error is small where V is piecewise linear between
nodes, but V jumps where the battery can just afford one more load run (or the fridge can
just be cooled without freezing), and states within a cell of such a cliff are mispriced;
in enumeration tests near an empty battery this costs at most about one secondary step.

Speed (a 144-step solve on the default grid takes about 15-25 ms in plain numpy):

* The T successor ``a T + b_on u_fr + d T_house(k)`` is an affine map of the grid, so the
  interpolation along T is a row gather of S and of its row differences per (k, u_fr),
  shared by all actions with that ``u_fr``.
* The E successor is ``E + delta`` with the same delta for every grid cell (clipped at
  ``e_hi`` when charging), so the interpolation along E is a constant fractional shift of
  the flattened array: two contiguous slice operations per action, no gathers. Each row
  carries pad cells holding a huge value on both sides, so shifts never wrap into the next
  row: successors below ``e_lo`` read the pad (infeasible) and the clipped charges are
  overwritten by the e_hi rule afterwards.
* Rows are restricted per stage to the temperatures reachable from the measured T0 (the
  hull of the successors of the lowest row under cooling and the highest row idle).

Grid (``DPGrid``)
-----------------
E: uniform on [e_lo, e_hi], step ``e_step_wh`` (shrunk so that it divides the range).
T: ``t_step_c`` on [t_lo, t_hi + t_fine_margin_c] (with t_hi a node) and ``t_coarse_step_c``
above, up to the first node >= max(T0, max T_house). Since a + d = 1 and b_on <= 0, T' is a
convex combination of T and T_house minus cooling, so T' <= max(T, max T_house): no
successor of a grid state lies above the grid and nothing is clamped at the top. Far above
the band the fridge is cooled whenever it can be (the slack term dominates every other
term) and V is close to linear in T there, so a coarse spacing loses little; set
``t_coarse_step_c = t_step_c`` for a uniform grid. Below t_lo nothing is feasible.
"""

from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from resilient_hems.control.mpc.problem import (
    ControllerModel,
    HorizonInputs,
    Plan,
    objective,
    simulate_model,
)

_BIG = 1e30  # value of an infeasible successor (finite, so the arithmetic stays clean)
_TOL_E = 1e-9  # the tolerances of simulate_model's feasibility test
_TOL_T = 1e-9
_TOL_G = 1e-12
_SNAP = 1e-6  # E shifts this close to a whole number of cells are taken as whole


@dataclass(frozen=True)
class DPGrid:
    """Grid of the dynamic programme.

    ``t_step_c`` is the temperature spacing on [t_lo, t_hi + t_fine_margin_c]; above it the
    spacing is ``t_coarse_step_c`` (up to max(T0, max T_house), which bounds every reachable
    temperature). ``e_step_wh`` is the battery spacing on [e_lo, e_hi], widened where
    more than ``max_e_cells`` cells would be needed (large batteries). ``dtype`` is the
    float type of the value arrays: float32 is about twice as fast and, with the offsets
    described in the module docstring, resolves the objective to ~1e-4 near good states.
    """

    t_step_c: float = 0.1
    e_step_wh: float = 20.0
    t_fine_margin_c: float = 2.0
    t_coarse_step_c: float = 1.0
    dtype: Literal["float32", "float64"] = "float32"
    max_e_cells: int = 432  # 5400 - 1080 Wh at 10 Wh; beyond it the spacing grows

    def __post_init__(self) -> None:
        for name in ("t_step_c", "e_step_wh", "t_coarse_step_c"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DPGrid.{name} must be positive, got {getattr(self, name)}")
        if not self.t_fine_margin_c >= 0:
            raise ValueError(f"DPGrid.t_fine_margin_c must be >= 0, got {self.t_fine_margin_c}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"DPGrid.dtype must be 'float32' or 'float64', got {self.dtype!r}")


def _t_grid(model: ControllerModel, grid: DPGrid, top: float) -> np.ndarray:
    """Nodes on [t_lo, top]: fine up to t_hi + margin (t_hi is a node), coarse above."""
    lo, hi, h = model.t_lo_c, model.t_hi_c, grid.t_step_c
    n_band = max(1, math.ceil((hi - lo) / h - 1e-9))
    band = lo + (hi - lo) * np.arange(n_band + 1) / n_band
    band[-1] = hi
    nodes = [band]
    if top > hi + 1e-12:
        n_fine = math.ceil((min(top, hi + grid.t_fine_margin_c) - hi) / h - 1e-9)
        nodes.append(hi + h * np.arange(1, n_fine + 1))
        last = hi + h * n_fine
        if top > last + 1e-12:
            n_coarse = math.ceil((top - last) / grid.t_coarse_step_c - 1e-9)
            nodes.append(last + grid.t_coarse_step_c * np.arange(1, n_coarse + 1))
    return np.concatenate(nodes)


def _check(model: ControllerModel, inputs: HorizonInputs) -> None:
    w = model.weights
    limit = w.battery * model.eta_charge * model.charge_unit_wh
    if w.gamma > limit * (1 + 1e-12):
        raise ValueError(
            "solve_dp assumes that storing usable PV is never worse than spilling it, which "
            f"needs weights.gamma <= weights.battery * eta_charge * E_c = {limit:g}; got "
            f"weights.gamma = {w.gamma:g}. Use the MILP for these weights."
        )
    if model.n < 1:
        raise ValueError(f"horizon N must be >= 1, got {model.n}")
    for name in ("pv_wh", "t_house_c", "secondary_wh"):
        if len(getattr(inputs, name)) < model.n:
            raise ValueError(f"inputs.{name} has fewer than N = {model.n} entries")


# An action: (u_fr, u_s, fast, net, cap, shift, cost)
#   net   PV minus load at the battery bus [Wh]; cap: charge cap of the mode [Wh]
#   shift E successor shift in grid cells (before clipping at e_hi)
#   cost  gamma, fast and secondary terms when not clipped
_Action = tuple[int, int, bool, float, float, float, float]


def _actions(model: ControllerModel, inputs: HorizonInputs, he: float) -> list[list[_Action]]:
    """The distinct actions of every stage that pass the step limits on Gamma."""
    w, n, unit = model.weights, model.n, model.charge_unit_wh
    normal = min(1.0, model.gamma_max) * unit
    fast_cap = model.gamma_max * unit
    eta_c, eta_d, eta_inv = model.eta_charge, model.eta_discharge, model.eta_inverter
    g_min, dis_max = model.gamma_min - _TOL_G, model.discharge_max_wh + _TOL_E
    pv_all = np.asarray(inputs.pv_wh, dtype=float)[:n].tolist()
    sec_all = np.asarray(inputs.secondary_wh, dtype=float)[:n].tolist()
    out = []
    for k in range(n):
        pv, sec = pv_all[k], sec_all[k]
        reward = w.secondary * (n - k)
        acts = []
        for u_fr in (0, 1):
            for u_s in (0, 1) if sec > 0 else (0,):
                load = u_fr * model.fridge_energy_wh + u_s * sec
                net = pv - load / eta_inv
                if net < 0:
                    gamma = net / unit
                    if gamma < g_min or -net > dis_max:
                        continue
                    modes = [(False, normal, net / eta_d, gamma)]
                else:
                    modes = [(False, normal, eta_c * min(net, normal), min(net, normal) / unit)]
                    if net > normal and fast_cap > normal:
                        c = min(net, fast_cap)
                        modes.append((True, fast_cap, eta_c * c, c / unit))
                for fast, cap, delta, gamma in modes:
                    shift = delta / he
                    if abs(shift - round(shift)) < _SNAP:
                        shift = float(round(shift))
                    cost = w.gamma * gamma + w.fast * max(gamma - 1.0, 0.0) - reward * u_s
                    acts.append((u_fr, u_s, fast, net, cap, shift, cost))
        out.append(acts)
    return out


def solve_dp(model: ControllerModel, inputs: HorizonInputs, grid: DPGrid = DPGrid()) -> Plan:
    """Minimise the MPC objective by dynamic programming (see the module docstring).

    Returns a Plan rolled out by ``simulate_model`` from the chosen decisions, with
    ``objective`` its exact J and ``info`` = {"value_estimate": V_0(T0, E0) from the grid,
    "n_states": grid cells evaluated, "n_t", "n_e": grid sizes}. ``status`` is "optimal",
    or "infeasible" if at some step no action respects the hard limits (the plan then takes
    the least violating action there).
    """
    t_start = time.perf_counter()
    _check(model, inputs)
    w, n = model.weights, model.n
    dt = np.dtype(grid.dtype)
    a_f, b_on, d_f = model.fridge_a, model.fridge_b_on_c, model.fridge_d
    t_lo, t_hi, e_lo, e_hi = model.t_lo_c, model.t_hi_c, model.e_lo_wh, model.e_hi_wh
    t_house = np.asarray(inputs.t_house_c, dtype=float)[:n]
    sec_on = np.asarray(inputs.secondary_wh, dtype=float)[:n] > 0
    t0, e0 = float(inputs.t_fr0_c), float(inputs.e_bat0_wh)

    # ---- grids and actions -------------------------------------------------------------
    tg = _t_grid(model, grid, max(t0, float(t_house.max())))
    nt = len(tg)
    # a large battery would make the grid (and memory) grow without bound: cap the cells
    m_e = max(1, min(math.ceil((e_hi - e_lo) / grid.e_step_wh - 1e-9), grid.max_e_cells))
    he = (e_hi - e_lo) / m_e
    eg = e_lo + he * np.arange(m_e + 1)
    acts = _actions(model, inputs, he)
    shifts = [a[5] for stage in acts for a in stage] or [0.0]
    # Row layout: pl pad cells, the m_e + 1 grid cells, ph pad cells (pads hold _BIG).
    pl = max(0, math.ceil(-min(shifts))) + 2
    ph = max(0, math.ceil(max(shifts))) + 2
    width = pl + m_e + 1 + ph
    col_e_hi = pl + m_e
    e_row = np.zeros(width)
    e_row[pl:col_e_hi + 1] = -w.battery * eg
    e_tile = np.tile(e_row, nt).astype(dt)
    # offsets O_k: the secondary rewards from step k on (their best case)
    off = np.where(sec_on, -w.secondary * model.time_weights, 0.0)
    off_l = off.tolist()

    # T successors of every grid row per stage and u_fr: cell index, weight, feasibility
    tp = a_f * tg[None, None, :] + (b_on * np.arange(2.0))[None, :, None] + (
        d_f * t_house
    )[:, None, None]
    pos = np.clip(tp, tg[0], tg[-1])
    t_idx = np.clip(np.searchsorted(tg, pos, side="right") - 1, 0, nt - 2)
    t_wt = ((pos - tg[t_idx]) / (tg[t_idx + 1] - tg[t_idx])).astype(dt)
    t_ok = tp >= t_lo - _TOL_T
    first_ok = np.where(t_ok.any(axis=2), t_ok.argmax(axis=2), nt)  # tp increases with T
    # slack cost of landing on each row from stage k (weight N - k)
    slack = (w.zeta * model.time_weights[:, None] * np.maximum(tg - t_hi, 0.0)).astype(dt)
    has_u = [[any(a[0] == u for a in stage) for u in (0, 1)] for stage in acts]

    # ---- reachable rows per stage (closed under the dynamics) --------------------------
    rows = np.empty((n + 1, 2), dtype=int)
    i0 = min(max(bisect.bisect_right(tg.tolist(), t0) - 1, 0), nt - 2)
    rows[0] = (i0, i0 + 1)
    for k in range(n):
        r0, r1 = rows[k]
        lo_i, hi_i = nt, -1
        for u in (0, 1):
            fr = max(r0, first_ok[k, u])
            if fr <= r1 and has_u[k][u]:
                lo_i = min(lo_i, t_idx[k, u, fr])
                hi_i = max(hi_i, t_idx[k, u, r1] + 1)
        rows[k + 1] = (lo_i, hi_i) if hi_i >= 0 else (r0, r1)

    # ---- backward pass -----------------------------------------------------------------
    stored: list[np.ndarray] = [np.empty((0, 0), dtype=dt)] * (n + 1)
    r0, r1 = rows[n]
    v = e_tile[r0 * width:(r1 + 1) * width].reshape(-1, width).copy()
    v += slack[n - 1, r0:r1 + 1, None]
    _reset_pads(v, pl, ph)
    stored[n] = v
    n_states = v.shape[0] * (m_e + 1)
    gamma_clip = (e_hi - eg) / (model.eta_charge * model.charge_unit_wh)
    clip_base = w.gamma * gamma_clip + w.fast * np.maximum(gamma_clip - 1.0, 0.0)
    for k in range(n - 1, -1, -1):
        r0, r1 = rows[k]
        r0n = rows[k + 1, 0]
        sn = stored[k + 1]
        dn = sn[1:] - sn[:-1]
        best = np.full((r1 - r0 + 1, width), _BIG, dtype=dt)
        reward = w.secondary * (n - k)
        off_k = off_l[k]
        for u in (0, 1):
            fr = max(r0, first_ok[k, u])
            if not has_u[k][u] or fr > r1:
                continue
            il = t_idx[k, u, fr:r1 + 1] - r0n
            g = np.take(sn, il, axis=0)
            corr = np.take(dn, il, axis=0)
            corr *= t_wt[k, u, fr:r1 + 1, None]
            g += corr
            gf = g.ravel()
            dg = gf[1:] - gf[:-1]
            bsub = best[fr - r0:]
            bf = bsub.ravel()
            size = bf.size
            tmp = corr.ravel()[: size - pl - ph]
            dst = bf[pl:size - ph]
            clips = []
            for a in acts[k]:
                if a[0] != u:
                    continue
                s = a[5]
                c = a[6] - off_k
                m = math.floor(s)
                f = s - m
                src = slice(pl + m, size - ph + m)
                if f > 0.0:
                    np.multiply(dg[src], f, out=tmp)
                    tmp += gf[src]
                    if c != 0.0:
                        tmp += c
                    np.minimum(dst, tmp, out=dst)
                elif c != 0.0:
                    np.add(gf[src], c, out=tmp)
                    np.minimum(dst, tmp, out=dst)
                else:
                    np.minimum(dst, gf[src], out=dst)
                if s > 0.0:  # cells whose charge is clipped at e_hi
                    clips.append((max(0, math.ceil(m_e - s - 1e-12)), -reward * a[1] - off_k))
            if clips:
                # clipped cells land on e_hi with Gamma = (e_hi - E) / (eta_c E_c)
                j_min = min(jc for jc, _ in clips)
                q = clip_base[j_min:].copy()
                q += [min([c for jc, c in clips if jc <= j] or [_BIG])
                      for j in range(j_min, m_e + 1)]
                blk = bsub[:, pl + j_min:col_e_hi + 1]
                np.minimum(blk, g[:, col_e_hi, None] + q.astype(dt)[None, :], out=blk)
        best.ravel()[:] += e_tile[r0 * width:(r1 + 1) * width]
        if k > 0:
            best += slack[k - 1, r0:r1 + 1, None]
        _reset_pads(best, pl, ph)
        stored[k] = best
        n_states += best.shape[0] * (m_e + 1)

    # ---- forward pass from the measured state ------------------------------------------
    tgl = tg.tolist()
    u_fr = np.zeros(n)
    u_s = np.zeros(n)
    fast = np.zeros(n, dtype=bool)
    feasible = True
    t_cur, e_cur = t0, e0
    eta_c, eta_d, unit = model.eta_charge, model.eta_discharge, model.charge_unit_wh
    e_fr = model.fridge_energy_wh
    pv_l = np.asarray(inputs.pv_wh, dtype=float)[:n].tolist()
    sec_l = np.asarray(inputs.secondary_wh, dtype=float)[:n].tolist()
    th_l = t_house.tolist()
    for k in range(n):
        sn = stored[k + 1]
        r0n, r1n = rows[k + 1]
        t_next = (a_f * t_cur + d_f * th_l[k], a_f * t_cur + b_on + d_f * th_l[k])
        t_pos = [_locate_t(tgl, tn, r0n, r1n) for tn in t_next]
        head = max(e_hi - e_cur, 0.0) / eta_c
        best_key = None
        choice = None
        for a in acts[k]:
            u, _, _, net, cap, _, cost = a
            if net >= 0:
                charge = min(net, cap, head)
                gamma = charge / unit
                en = e_cur + eta_c * charge
                viol = 0.0
                if charge < min(net, cap):  # clipped at e_hi: recompute the Gamma terms
                    cost = (w.gamma * gamma + w.fast * max(gamma - 1.0, 0.0)
                            - w.secondary * (n - k) * a[1])
            else:
                en = e_cur + net / eta_d
                viol = max(e_lo - _TOL_E - en, 0.0) / unit
            tn = t_next[u]
            viol += max(t_lo - _TOL_T - tn, 0.0)
            cost += _interp(sn, t_pos[u], (en - e_lo) / he, pl, m_e)
            key = (viol > 0.0, viol, cost)
            if best_key is None or key < best_key:
                best_key, choice = key, a
        if choice is None:  # no action passes the step limits on Gamma / discharge
            feasible = False
            u_k, us_k, fast_k = 0, 0, False
        else:
            feasible &= not best_key[0]
            u_k, us_k, fast_k = choice[0], choice[1], choice[2]
        u_fr[k], u_s[k], fast[k] = u_k, us_k, fast_k
        # advance exactly as simulate_model does
        net = pv_l[k] - (u_k * e_fr + us_k * sec_l[k]) / model.eta_inverter
        if net >= 0:
            cap = (model.gamma_max if fast_k else min(1.0, model.gamma_max)) * unit
            e_cur = e_cur + eta_c * min(net, cap, max(e_hi - e_cur, 0.0) / eta_c)
        else:
            e_cur = e_cur + net / eta_d
        t_cur = t_next[u_k]

    gamma, t_fr, e_bat, ok = simulate_model(model, inputs, u_fr, u_s, fast)
    obj = objective(model, u_s, gamma, t_fr, e_bat)
    r0, r1 = rows[0]
    v0 = _interp(stored[0], _locate_t(tgl, t0, r0, r1), (e0 - e_lo) / he, pl, m_e)
    v0 += w.battery * e0 + float(off.sum())
    return Plan(
        u_fr=u_fr,
        u_s=u_s,
        gamma=gamma,
        t_fr_c=t_fr,
        e_bat_wh=e_bat,
        objective=obj,
        status="optimal" if feasible and bool(ok.all()) else "infeasible",
        gap=0.0,
        solve_time_s=time.perf_counter() - t_start,
        info={"value_estimate": v0, "n_states": float(n_states), "n_t": float(nt),
              "n_e": float(m_e + 1)},
    )


def _reset_pads(v: np.ndarray, pl: int, ph: int) -> None:
    v[:, :pl] = _BIG
    v[:, v.shape[1] - ph:] = _BIG


def _locate_t(tgl: list[float], t: float, r0: int, r1: int) -> tuple[int, float]:
    """Local cell index and weight of temperature t in rows r0..r1 (clamped)."""
    i = min(max(bisect.bisect_right(tgl, t) - 1, r0), r1 - 1)
    wt = (t - tgl[i]) / (tgl[i + 1] - tgl[i])
    return i - r0, min(max(wt, 0.0), 1.0)


def _interp(v: np.ndarray, t_pos: tuple[int, float], x: float, pl: int, m_e: int) -> float:
    """Bilinear interpolation of a stage array at (t_pos, E cell position x), clamped."""
    i, wt = t_pos
    j = min(max(math.floor(x), 0), m_e - 1)
    we = min(max(x - j, 0.0), 1.0)
    j += pl
    row0 = float(v[i, j]) + we * (float(v[i, j + 1]) - float(v[i, j]))
    row1 = float(v[i + 1, j]) + we * (float(v[i + 1, j + 1]) - float(v[i + 1, j]))
    return row0 + wt * (row1 - row0)
