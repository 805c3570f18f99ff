"""The MPC problem solved by dynamic programming on a (fridge temperature, battery energy) grid.

Same decisions and objective as the MILP (see ``problem``): at each step k the actions are
``u_fr`` in {0, 1}, ``u_s`` in {0, 1} (0 where there is no secondary demand) and a charge
mode in {normal, fast} (only distinct when the PV surplus exceeds the normal cap). Given an
action the battery flow follows ``simulate_model``: a surplus charges the battery up to the
mode's cap and never past ``e_hi``, a deficit is drawn from the battery. Storing usable PV
is never worse than spilling it when ``gamma_w <= battery_w * eta_charge * E_c`` (a stored
Wh is worth at least ``battery_w * eta_charge`` in the next state and costs
``gamma_w / E_c``), which ``solve_dp`` checks.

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

Implementation notes (these make a 144-step solve take milliseconds in plain numpy):

* ``W_k = V_k - battery_w E`` is stored instead of V_k: the battery term of the stage cost
  is linear in E', so linear interpolation of W along E gives it exactly, and the cost of
  an action becomes a scalar except where the charge is clipped at ``e_hi``.
* The T successor ``a T + b_on u_fr + d T_house(k)`` is an affine map of the grid, so the
  interpolation along T is one row gather (plus one of the row differences) per (k, u_fr),
  shared by all actions with that ``u_fr``.
* The E successor is ``E + delta`` with the same delta for every grid point (clipped at
  ``e_hi`` for charging), so the interpolation along E is a constant fractional column
  shift: two slice operations per action, no gathers.
* Only the grid cells that can be reached from the measured state are computed: rows and
  columns are restricted per stage to the hull of the reachable set (T: the successors of
  the lowest/highest row under cooling/idling; E: under the largest discharge/charge).

Grid (``DPGrid``)
-----------------
E: uniform on [e_lo, e_hi], step ``e_step_wh`` (shrunk so that it divides the range).
T: ``t_step_c`` on [t_lo, t_hi + t_fine_margin_c] and ``t_coarse_step_c`` above, up to the
first grid point >= max(T0, max T_house). Since a + d = 1 and b_on <= 0, T' is a convex
combination of T and T_house minus cooling, so T' <= max(T, max T_house): no successor of a
grid state lies above the grid, and nothing is clamped at the top. Far above the band the
fridge is simply cooled whenever it can be (the slack term dominates every other term) and
V is close to linear in T there, so a coarse spacing loses little; set
``t_coarse_step_c = t_step_c`` for a uniform grid. Below t_lo nothing is feasible.
"""

from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass

import numpy as np

from resilient_hems.control.mpc.problem import (
    ControllerModel,
    HorizonInputs,
    Plan,
    objective,
    simulate_model,
)

_BIG = 1e30  # value of an infeasible action (finite, so the arithmetic stays clean)
_TOL_E = 1e-9  # the tolerances of simulate_model's feasibility test
_TOL_T = 1e-9
_TOL_G = 1e-12


@dataclass(frozen=True)
class DPGrid:
    """Grid of the dynamic programme.

    ``t_step_c`` is the temperature spacing on [t_lo, t_hi + t_fine_margin_c]; above it the
    spacing is ``t_coarse_step_c`` (up to max(T0, max T_house), which bounds every reachable
    temperature). ``e_step_wh`` is the battery spacing on [e_lo, e_hi].
    """

    t_step_c: float = 0.1
    e_step_wh: float = 20.0
    t_fine_margin_c: float = 2.0
    t_coarse_step_c: float = 1.0

    def __post_init__(self) -> None:
        for name in ("t_step_c", "e_step_wh", "t_coarse_step_c"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DPGrid.{name} must be positive, got {getattr(self, name)}")
        if self.t_fine_margin_c < 0:
            raise ValueError(
                f"DPGrid.t_fine_margin_c must be >= 0, got {self.t_fine_margin_c}"
            )


@dataclass
class _Action:
    u_fr: int
    u_s: int
    fast: bool
    net: float  # PV minus load at the battery bus [Wh]
    cap: float  # charge cap of the mode [Wh]
    shift: float  # E successor shift in grid cells (before clipping at e_hi)
    cost: float  # gamma, fast and secondary terms when not clipped


def _t_grid(model: ControllerModel, grid: DPGrid, top: float) -> np.ndarray:
    lo, h, big_h = model.t_lo_c, grid.t_step_c, grid.t_coarse_step_c
    top = max(top, lo + h)
    split = max(model.t_hi_c + grid.t_fine_margin_c, lo + h)
    n_fine = math.ceil((min(top, split) - lo) / h - 1e-9)
    fine = lo + h * np.arange(n_fine + 1)
    if fine[-1] >= top - 1e-12:
        return fine
    n_coarse = math.ceil((top - fine[-1]) / big_h - 1e-9)
    return np.concatenate([fine, fine[-1] + big_h * np.arange(1, n_coarse + 1)])


def _check(model: ControllerModel, inputs: HorizonInputs) -> None:
    w = model.weights
    limit = w.battery * model.eta_charge * model.charge_unit_wh
    if w.gamma > limit * (1 + 1e-12):
        raise ValueError(
            f"solve_dp assumes that storing usable PV is never worse than spilling it, which "
            f"needs weights.gamma <= weights.battery * eta_charge * E_c = {limit:g}; got "
            f"weights.gamma = {w.gamma:g}. Use the MILP for these weights."
        )
    for name in ("pv_wh", "t_house_c", "secondary_wh"):
        if len(getattr(inputs, name)) < model.n:
            raise ValueError(f"inputs.{name} has fewer than N = {model.n} entries")


def _actions(model: ControllerModel, inputs: HorizonInputs, he: float) -> list[list[_Action]]:
    """The distinct, step-feasible actions of every stage (battery side only)."""
    w, n, unit = model.weights, model.n, model.charge_unit_wh
    normal = min(1.0, model.gamma_max) * unit
    fast_cap = model.gamma_max * unit
    out = []
    for k in range(n):
        pv, sec = float(inputs.pv_wh[k]), float(inputs.secondary_wh[k])
        acts = []
        for u_fr in (0, 1):
            for u_s in (0, 1) if sec > 0 else (0,):
                load = u_fr * model.fridge_energy_wh + u_s * sec
                net = pv - load / model.eta_inverter
                modes = [(False, normal)]
                if net > normal and fast_cap > normal:
                    modes.append((True, fast_cap))
                for fast, cap in modes:
                    if net >= 0:
                        gamma = min(net, cap) / unit
                        delta = model.eta_charge * min(net, cap)
                    else:
                        gamma = net / unit
                        delta = net / model.eta_discharge
                        if gamma < model.gamma_min - _TOL_G or -net > model.discharge_max_wh + _TOL_E:
                            continue
                    shift = delta / he
                    if abs(shift - round(shift)) < 1e-9:
                        shift = float(round(shift))
                    cost = (w.gamma * gamma + w.fast * max(gamma - 1.0, 0.0)
                            - w.secondary * (n - k) * u_s)
                    acts.append(_Action(u_fr, u_s, fast, net, cap, shift, cost))
        out.append(acts)
    return out


def solve_dp(model: ControllerModel, inputs: HorizonInputs, grid: DPGrid = DPGrid()) -> Plan:
    """Minimise the MPC objective by dynamic programming (see the module docstring)."""
    t_start = time.perf_counter()
    _check(model, inputs)
    w, n = model.weights, model.n
    a_f, b_on, d_f = model.fridge_a, model.fridge_b_on_c, model.fridge_d
    t_lo, t_hi, e_lo, e_hi = model.t_lo_c, model.t_hi_c, model.e_lo_wh, model.e_hi_wh
    t_house = np.asarray(inputs.t_house_c[:n], dtype=float)
    t0, e0 = float(inputs.t_fr0_c), float(inputs.e_bat0_wh)

    # ---- grids -------------------------------------------------------------------------
    tg = _t_grid(model, grid, max(t0, float(t_house.max())))
    nt = len(tg)
    m_e = max(1, math.ceil((e_hi - e_lo) / grid.e_step_wh - 1e-9))
    he = (e_hi - e_lo) / m_e
    eg = e_lo + he * np.arange(m_e + 1)
    acts = _actions(model, inputs, he)
    tw = model.time_weights

    # T successors of every grid row, per stage and u_fr: index of the cell, weight, cost.
    tp = a_f * tg[None, None, :] + (b_on * np.arange(2.0))[None, :, None] + (
        d_f * t_house
    )[:, None, None]
    pos = np.clip(tp, tg[0], tg[-1])
    t_idx = np.clip(np.searchsorted(tg, pos, side="right") - 1, 0, nt - 2)
    t_wt = (pos - tg[t_idx]) / (tg[t_idx + 1] - tg[t_idx])
    t_cost = w.zeta * tw[:, None, None] * np.maximum(tp - t_hi, 0.0)
    t_ok = tp >= t_lo - _TOL_T
    # first feasible row per (k, u): rows are sorted and tp is increasing in T
    first_ok = np.where(t_ok.any(axis=2), t_ok.argmax(axis=2), nt)

    # ---- reachable rows/columns per stage (closed under the dynamics) ------------------
    rows = np.empty((n + 1, 2), dtype=int)
    cols = np.empty((n + 1, 2), dtype=int)
    i0 = min(max(bisect.bisect_right(tg.tolist(), t0) - 1, 0), nt - 2)
    rows[0] = (i0, i0 + 1)
    j0 = min(max(math.floor((e0 - e_lo) / he), 0), m_e - 1)
    cols[0] = (j0, j0 + 1)
    for k in range(n):
        r0, r1 = rows[k]
        lo_i, hi_i = nt, -1
        for u in (0, 1):
            if not any(a.u_fr == u for a in acts[k]):
                continue
            fr = max(r0, first_ok[k, u])
            if fr <= r1:
                lo_i = min(lo_i, t_idx[k, u, fr])
                hi_i = max(hi_i, t_idx[k, u, r1] + 1)
        if hi_i < 0:  # nothing feasible from any row: keep the rows (values stay BIG)
            lo_i, hi_i = r0, r1
        rows[k + 1] = (lo_i, hi_i)
        c0, c1 = cols[k]
        if acts[k]:
            s_min = min(a.shift for a in acts[k])
            s_max = max(a.shift for a in acts[k])
            nc0 = min(max(c0 + math.floor(s_min), 0), m_e - 1)
            nc1 = min(c1 + max(math.floor(s_max), 0) + 1, m_e)
        else:
            nc0, nc1 = c0, c1
        cols[k + 1] = (nc0, max(nc1, nc0 + 1))

    # ---- backward pass -----------------------------------------------------------------
    values: list[np.ndarray] = [np.empty((0, 0))] * (n + 1)
    r0n, r1n = rows[n]
    c0n, c1n = cols[n]
    values[n] = np.repeat((-w.battery * eg[c0n:c1n + 1])[None, :], r1n - r0n + 1, axis=0)
    n_states = values[n].size
    # clip region cost: Gamma = (e_hi - e_j) / (eta_c E_c) for columns j
    gamma_clip = (e_hi - eg) / (model.eta_charge * model.charge_unit_wh)
    clip_base = w.gamma * gamma_clip + w.fast * np.maximum(gamma_clip - 1.0, 0.0)
    for k in range(n - 1, -1, -1):
        r0, r1 = rows[k]
        c0, c1 = cols[k]
        r0n = rows[k + 1, 0]
        c0n = cols[k + 1, 0]
        wn = values[k + 1]
        dn = wn[1:] - wn[:-1]
        best = np.full((r1 - r0 + 1, c1 - c0 + 1), _BIG)
        for u in (0, 1):
            acts_u = [a for a in acts[k] if a.u_fr == u]
            fr = max(r0, first_ok[k, u])
            if not acts_u or fr > r1:
                continue
            il = t_idx[k, u, fr:r1 + 1] - r0n
            g = np.take(wn, il, axis=0)
            g += t_wt[k, u, fr:r1 + 1, None] * np.take(dn, il, axis=0)
            g += t_cost[k, u, fr:r1 + 1, None]
            dg = g[:, 1:] - g[:, :-1]
            bsub = best[fr - r0:]
            tmp = np.empty_like(g)
            for a in acts_u:
                s = a.shift
                m = math.floor(s)
                f = s - m
                j_lo = max(c0, math.ceil(-s - 1e-12)) if s < 0 else c0
                j_clip = math.ceil(m_e - s - 1e-12) if s > 0 else m_e + 1
                j_hi = min(c1 + 1, j_clip)
                if j_lo < j_hi:
                    src = slice(j_lo + m - c0n, j_hi + m - c0n)
                    t = tmp[:, : j_hi - j_lo]
                    if f > 0.0:
                        np.multiply(dg[:, src], f, out=t)
                        t += g[:, src]
                        t += a.cost
                    else:
                        np.add(g[:, src], a.cost, out=t)
                    dst = bsub[:, j_lo - c0:j_hi - c0]
                    np.minimum(dst, t, out=dst)
                if j_clip <= c1:
                    ja = max(j_clip, c0)
                    cc = clip_base[ja:c1 + 1] - w.secondary * (n - k) * a.u_s
                    dst = bsub[:, ja - c0:]
                    np.minimum(dst, g[:, m_e - c0n, None] + cc[None, :], out=dst)
        best -= w.battery * eg[c0:c1 + 1]
        values[k] = best
        n_states += best.size

    # ---- forward pass from the measured state ------------------------------------------
    tgl = tg.tolist()
    u_fr = np.zeros(n)
    u_s = np.zeros(n)
    fast = np.zeros(n, dtype=bool)
    feasible = True
    t_cur, e_cur = t0, e0
    eta_c, eta_d, unit = model.eta_charge, model.eta_discharge, model.charge_unit_wh
    for k in range(n):
        wn = values[k + 1]
        (r0n, r1n), (c0n, c1n) = rows[k + 1], cols[k + 1]
        th = float(t_house[k])
        t_next = [a_f * t_cur + b_on * u + d_f * th for u in (0.0, 1.0)]
        t_pos = [_locate_t(tgl, tn, r0n, r1n) for tn in t_next]
        best_key = None
        choice = None
        for a in acts[k]:
            tn = t_next[a.u_fr]
            if a.net >= 0:
                charge = min(a.net, a.cap, max(e_hi - e_cur, 0.0) / eta_c)
                gamma = charge / unit
                en = e_cur + eta_c * charge
                viol = 0.0
            else:
                gamma = a.net / unit
                en = e_cur + a.net / eta_d
                viol = max(e_lo - _TOL_E - en, 0.0) / unit
            viol += max(t_lo - _TOL_T - tn, 0.0)
            cost = (w.zeta * (n - k) * max(tn - t_hi, 0.0) + w.gamma * gamma
                    + w.fast * max(gamma - 1.0, 0.0) - w.secondary * (n - k) * a.u_s)
            if k == n - 1:
                cost -= w.battery * en
            else:
                cost += _interp(wn, t_pos[a.u_fr], en, e_lo, he, c0n, c1n)
            key = (viol > 0.0, viol, cost)
            if best_key is None or key < best_key:
                best_key, choice = key, a
        if choice is None:  # no action passes the step limits (gamma_min / discharge cap)
            feasible = False
            choice = _Action(0, 0, False, 0.0, 0.0, 0.0, 0.0)
        elif best_key[0]:
            feasible = False
        u_fr[k], u_s[k], fast[k] = choice.u_fr, choice.u_s, choice.fast
        # advance exactly as simulate_model does
        load = choice.u_fr * model.fridge_energy_wh + choice.u_s * float(inputs.secondary_wh[k])
        net = float(inputs.pv_wh[k]) - load / model.eta_inverter
        if net >= 0:
            cap = (model.gamma_max if choice.fast else min(1.0, model.gamma_max)) * unit
            e_cur = e_cur + eta_c * min(net, cap, max(e_hi - e_cur, 0.0) / eta_c)
        else:
            e_cur = e_cur + net / eta_d
        t_cur = t_next[choice.u_fr]

    gamma, t_fr, e_bat, ok = simulate_model(model, inputs, u_fr, u_s, fast)
    obj = objective(model, u_s, gamma, t_fr, e_bat)
    r0, r1 = rows[0]
    c0, c1 = cols[0]
    v0 = _interp(values[0], _locate_t(tgl, t0, r0, r1), e0, e_lo, he, c0, c1) + w.battery * e0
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
        info={"value_estimate": float(v0), "n_states": float(n_states),
              "n_t": float(nt), "n_e": float(m_e + 1)},
    )


def _locate_t(tgl: list[float], t: float, r0: int, r1: int) -> tuple[int, float]:
    """Local cell index and weight of temperature t in rows r0..r1 (clamped)."""
    i = min(max(bisect.bisect_right(tgl, t) - 1, r0), r1 - 1)
    wt = (t - tgl[i]) / (tgl[i + 1] - tgl[i])
    return i - r0, min(max(wt, 0.0), 1.0)


def _interp(
    v: np.ndarray, t_pos: tuple[int, float], e: float, e_lo: float, he: float, c0: int, c1: int,
) -> float:
    """Bilinear interpolation of a stage array (columns c0..c1) at (t_pos, e), clamped."""
    i, wt = t_pos
    x = (e - e_lo) / he
    j = min(max(math.floor(x), c0), c1 - 1)
    we = min(max(x - j, 0.0), 1.0)
    j -= c0
    row0 = v[i, j] + we * (v[i, j + 1] - v[i, j])
    row1 = v[i + 1, j] + we * (v[i + 1, j + 1] - v[i + 1, j])
    return float(row0 + wt * (row1 - row0))
