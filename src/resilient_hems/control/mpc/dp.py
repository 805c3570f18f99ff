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
One pass is backward value iteration over a grid with bilinear interpolation of V_{k+1},
then a forward pass from the measured (continuous) state that picks, at each step, the
action minimising stage cost + interpolated V_{k+1} at the *exact* successor; the plan is
then rolled out by ``simulate_model``, so its trajectory is the model's, not the grid's.

A solve takes two passes (``DPGrid.guide``):

1. a guide pass on a coarse grid (0.2 degC x 20 Wh) over the whole battery range;
2. a pass on the fine grid (0.1 degC x 1.25 Wh) restricted, stage by stage, to a tube of
   +- 200 Wh around the guide plan's battery trajectory. Cells outside the tube count as
   infeasible, so the pass returns a plan that is feasible for the model and optimal for
   the fine grid among plans that stay in the tube. If the plan runs along an edge of the
   tube that is not a battery limit, the tube may have hidden a better plan: the pass is
   repeated around that plan with a tube twice as wide (three tube passes at most; a
   warm-started solve, below, first retries with a guide pass).

The better of the plans (by their exact J) is then refined (``DPGrid.refine``, module
``refine``): with its compressor schedule fixed, its secondary schedule and charge modes
are re-solved by a one-dimensional DP on a 0.25 Wh battery grid, which resolves the
"one more run" cliffs that the temperature interpolation smears (about 3 ms; the refined
plan is kept only if its exact J is lower). In a closed loop, :class:`WarmDP` centres the
tube on the previous plan instead (one step on, offset to the measured energy), which
saves the guide pass.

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
just be cooled without freezing), and states within a cell of such a cliff are mispriced.
Those cliffs sit at every energy level from which the rest of the night's loads can just be
carried, not only near e_lo, so the error shrinks only about linearly with the E spacing:
this is why the second pass is fine in E (1.25 Wh) and narrow (a tube) rather than fine
everywhere. Where the cliff's energy depends on the fridge temperature, interpolating
between two rows smears it over much more than an E cell; the refinement removes that part
for the secondary schedule, not for the compressor's (a plan that should shift a compressor
run to afford a fan-and-light step keeps that error). ``hems bench`` measures what is left
against HiGHS and a grid 4x finer.

Speed (a 144-step solve takes about 25 ms warm-started, 45 ms with the guide pass, in
plain numpy on one core, refinement included):

* The T successor ``a T + b_on u_fr + d T_house(k)`` is an affine map of the grid, so the
  interpolation along T is a row gather of S and of its row differences per (k, u_fr),
  shared by all actions with that ``u_fr``.
* The E successor is ``E + delta`` with the same delta for every grid cell (clipped at
  ``e_hi`` when charging), so the interpolation along E is a constant fractional shift of
  the stage's columns: two slices per action, no gathers. Each stage holds its own window
  of columns of one global E grid, so a window's offset only adds a whole number of cells
  to the shift; successors outside the next window (below ``e_lo`` or outside the tube)
  are left infeasible, and clipped charges are handled by the e_hi rule.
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
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from resilient_hems.control.mpc.dpcore import TOL_E, Action, lerp, shift, successor
from resilient_hems.control.mpc.problem import (
    ControllerModel,
    HorizonInputs,
    Plan,
    objective,
    simulate_model,
)
from resilient_hems.control.mpc.refine import DEFAULT_REFINE, RefineGrid, refine_secondary
from resilient_hems.messages import SolveStatus
from resilient_hems.models.fridge import next_temperature_c

_BIG = 1e30  # value of an infeasible successor (finite, so the arithmetic stays clean)
_TOL_T = 1e-9  # the tolerances of simulate_model's feasibility test (TOL_E: dpcore)
_TOL_G = 1e-12
_SNAP = 1e-6  # E shifts this close to a whole number of cells are taken as whole


@dataclass(frozen=True)
class DPGrid:
    """Grid of the dynamic programme.

    ``t_step_c`` is the temperature spacing on [t_lo, t_hi + t_fine_margin_c]; above it the
    spacing is ``t_coarse_step_c`` (up to max(T0, max T_house), which bounds every reachable
    temperature). ``e_step_wh`` is the battery spacing.

    With ``guide`` = (t_step_c, e_step_wh) the solve takes two passes: a guide pass on that
    coarser grid over the whole battery range, then a pass on this grid restricted to a tube
    of +- ``tube_half_width_wh`` around the guide plan's battery trajectory (cells outside
    the tube count as infeasible, so the plan is always a feasible one of this grid, and the
    better of the two plans is returned). With ``guide = None`` one pass covers the whole
    range, with the spacing widened where more than ``max_e_cells`` cells would be needed.
    ``dtype`` is the float type of the value arrays: float32 is about twice as fast and,
    with the offsets described in the module docstring, resolves the objective to ~1e-4
    near good states. ``refine`` re-solves the secondary schedule and charge modes of the
    plan on a fine battery grid with its compressor schedule fixed (``refine``); None
    skips it.
    """

    t_step_c: float = 0.1
    e_step_wh: float = 1.25
    t_fine_margin_c: float = 0.5
    t_coarse_step_c: float = 4.0
    dtype: Literal["float32", "float64"] = "float32"
    guide: tuple[float, float] | None = (0.2, 20.0)
    tube_half_width_wh: float = 200.0
    max_e_cells: int = 432  # 5400 - 1080 Wh at 10 Wh; beyond it the spacing grows
    refine: RefineGrid | None = DEFAULT_REFINE

    def __post_init__(self) -> None:
        for name in ("t_step_c", "e_step_wh", "t_coarse_step_c", "tube_half_width_wh"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DPGrid.{name} must be positive, got {getattr(self, name)}")
        if self.guide is not None and not (
            len(self.guide) == 2 and all(x > 0 for x in self.guide)
        ):
            raise ValueError(
                f"DPGrid.guide must be None or two positive spacings, got {self.guide!r}"
            )
        if self.max_e_cells < 1:
            raise ValueError(f"DPGrid.max_e_cells must be >= 1, got {self.max_e_cells}")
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
    limit = w.battery * model.battery.eta_charge * model.battery.charge_limit_wh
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


def _actions(model: ControllerModel, inputs: HorizonInputs) -> list[list[Action]]:
    """The distinct actions of every stage that pass the step limits on Gamma."""
    w, n, unit = model.weights, model.n, model.battery.charge_limit_wh
    normal = min(1.0, model.gamma_max) * unit
    fast_cap = model.gamma_max * unit
    b, eta_inv = model.battery, model.eta_inverter
    eta_c, eta_d = b.eta_charge, b.eta_discharge
    g_min, dis_max = model.gamma_min - _TOL_G, model.battery.discharge_limit_wh + TOL_E
    pv_all = np.asarray(inputs.pv_wh, dtype=float)[:n].tolist()
    sec_all = np.asarray(inputs.secondary_wh, dtype=float)[:n].tolist()
    out = []
    for k in range(n):
        pv, sec = pv_all[k], sec_all[k]
        reward = w.secondary * (n - k)
        acts = []
        for u_fr in (0, 1):
            for u_s in (0, 1) if sec > 0 else (0,):
                load = u_fr * model.fridge.energy_on_wh + u_s * sec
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
                    cost = w.gamma * gamma + w.fast * max(gamma - 1.0, 0.0) - reward * u_s
                    acts.append((u_fr, u_s, fast, net, cap, delta, cost))
        out.append(acts)
    return out


@dataclass
class _Stages:
    """What every pass shares: the T grid and its successors, the actions, the offsets."""

    model: ControllerModel
    inputs: HorizonInputs
    dtype: np.dtype
    tg: np.ndarray
    t_idx: np.ndarray  # (n, 2, nt): cell of the T successor of each row per (k, u_fr)
    t_wt: np.ndarray  # its interpolation weight
    first_ok: np.ndarray  # (n, 2): first row whose successor stays above t_lo
    slack: np.ndarray  # (n, nt): slack cost of landing on each row from stage k
    rows: np.ndarray  # (n + 1, 2): reachable rows per stage
    acts: list[list[Action]]
    has_u: list[list[bool]]
    offsets: list[float]  # O_k of the module docstring


@dataclass(frozen=True)
class _EWindows:
    """Battery grid of one pass: nodes e_lo + step_wh * c, c = 0..cells; stage k holds
    the columns lo[k]..hi[k]."""

    step_wh: float
    cells: int
    lo: np.ndarray
    hi: np.ndarray


def _stages(model: ControllerModel, inputs: HorizonInputs, grid: DPGrid,
            acts: list[list[Action]]) -> _Stages:
    n, w = model.n, model.weights
    t_house = np.asarray(inputs.t_house_c, dtype=float)[:n]
    sec_on = np.asarray(inputs.secondary_wh, dtype=float)[:n] > 0
    t0 = float(inputs.t_fr0_c)
    dt = np.dtype(grid.dtype)
    tg = _t_grid(model, grid, max(t0, float(t_house.max())))
    nt = len(tg)
    tp = next_temperature_c(tg[None, None, :], np.arange(2.0)[None, :, None],
                            t_house[:, None, None], model.fridge)
    pos = np.clip(tp, tg[0], tg[-1])
    t_idx = np.clip(np.searchsorted(tg, pos, side="right") - 1, 0, nt - 2)
    t_wt = ((pos - tg[t_idx]) / (tg[t_idx + 1] - tg[t_idx])).astype(dt)
    t_ok = tp >= model.t_lo_c - _TOL_T
    first_ok = np.where(t_ok.any(axis=2), t_ok.argmax(axis=2), nt)  # tp increases with T
    slack = (w.zeta * model.time_weights[:, None] * np.maximum(tg - model.t_hi_c, 0.0)
             ).astype(dt)
    has_u = [[any(a[0] == u for a in stage) for u in (0, 1)] for stage in acts]
    # reachable rows per stage (closed under the dynamics)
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
    offsets = np.where(sec_on, -w.secondary * model.time_weights, 0.0).tolist()
    return _Stages(model, inputs, dt, tg, t_idx, t_wt, first_ok, slack, rows, acts, has_u,
                   offsets)


def _full_windows(model: ControllerModel, step_wh: float, max_cells: int) -> _EWindows:
    span = model.battery.e_hi_wh - model.battery.e_lo_wh
    cells = max(1, min(math.ceil(span / step_wh - 1e-9), max_cells))
    n1 = model.n + 1
    return _EWindows(span / cells, cells, np.zeros(n1, dtype=int), np.full(n1, cells))


def _tube_windows(model: ControllerModel, step_wh: float, half_wh: float,
                  e_path: np.ndarray) -> _EWindows:
    """Columns within +- half_wh of the battery path (E(0), E(1), ..., E(N))."""
    span = model.battery.e_hi_wh - model.battery.e_lo_wh
    cells = max(1, math.ceil(span / step_wh - 1e-9))
    he = span / cells
    x = (np.asarray(e_path, dtype=float) - model.battery.e_lo_wh) / he
    lo = np.clip(np.floor(x - half_wh / he), 0, cells - 1).astype(int)
    hi = np.clip(np.ceil(x + half_wh / he), lo + 1, cells).astype(int)
    return _EWindows(he, cells, lo, hi)


def _backward(st: _Stages, ew: _EWindows) -> list[np.ndarray]:
    """S_k on every stage's window (module docstring); cells outside a window are
    infeasible for the pass."""
    model, n, dt = st.model, st.model.n, st.dtype
    w = model.weights
    he, m_e, lo, hi = ew.step_wh, ew.cells, ew.lo, ew.hi
    b = model.battery
    e_nodes = b.e_lo_wh + he * np.arange(m_e + 1)
    gamma_clip = (b.e_hi_wh - e_nodes) / (b.eta_charge * b.charge_limit_wh)
    clip_base = w.gamma * gamma_clip + w.fast * np.maximum(gamma_clip - 1.0, 0.0)

    def e_term(k: int) -> np.ndarray:
        return (-w.battery * e_nodes[lo[k]:hi[k] + 1]).astype(dt)

    stored: list[np.ndarray] = [np.empty((0, 0), dtype=dt)] * (n + 1)
    r0, r1 = st.rows[n]
    v = np.empty((r1 - r0 + 1, hi[n] - lo[n] + 1), dtype=dt)
    v[:] = e_term(n)
    v += st.slack[n - 1, r0:r1 + 1, None]
    stored[n] = v
    for k in range(n - 1, -1, -1):
        r0, r1 = st.rows[k]
        r0n = st.rows[k + 1, 0]
        sn = stored[k + 1]
        wn, wk = sn.shape[1], hi[k] - lo[k] + 1
        dn = sn[1:] - sn[:-1]
        best = np.full((r1 - r0 + 1, wk), _BIG, dtype=dt)
        buf = np.empty_like(best)
        dm = int(lo[k] - lo[k + 1])
        reward = w.secondary * (n - k)
        off_k = st.offsets[k]
        clip_reaches = hi[k + 1] == m_e
        for u in (0, 1):
            fr = max(r0, st.first_ok[k, u])
            if not st.has_u[k][u] or fr > r1:
                continue
            il = st.t_idx[k, u, fr:r1 + 1] - r0n
            g = np.take(sn, il, axis=0)
            corr = np.take(dn, il, axis=0)
            corr *= st.t_wt[k, u, fr:r1 + 1, None]
            g += corr
            dg = g[:, 1:] - g[:, :-1]
            bsub = best[fr - r0:]
            nr = bsub.shape[0]
            clips = []
            for a in st.acts[k]:
                if a[0] != u:
                    continue
                sh = shift(a[5], he, dm, wk, wn, _SNAP)
                mm, f, j0, j1 = sh.whole, sh.frac, sh.first, sh.stop
                c = a[6]  # the stage's offset O_k is subtracted once, below
                if j1 > j0:
                    dst = bsub[:, j0:j1]
                    src = g[:, j0 + mm:j1 + mm]
                    tmp = buf[:nr, :j1 - j0]
                    if f > 0.0:
                        np.multiply(dg[:, j0 + mm:j1 + mm], f, out=tmp)
                        tmp += src
                        if c != 0.0:
                            tmp += c
                        np.minimum(dst, tmp, out=dst)
                    elif c != 0.0:
                        np.add(src, c, out=tmp)
                        np.minimum(dst, tmp, out=dst)
                    else:
                        np.minimum(dst, src, out=dst)
                if sh.cells > 0.0 and clip_reaches:  # cells whose charge is clipped at e_hi
                    clips.append((max(0, math.ceil(m_e - sh.cells - 1e-12)), -reward * a[1]))
            if clips:
                # clipped cells land on e_hi with Gamma = (e_hi - E) / (eta_c E_c)
                j_min = max(min(jc for jc, _ in clips), int(lo[k]))
                if j_min <= hi[k]:
                    q = clip_base[j_min:hi[k] + 1].copy()
                    q += [min([c for jc, c in clips if jc <= j] or [_BIG])
                          for j in range(j_min, hi[k] + 1)]
                    blk = bsub[:, j_min - lo[k]:]
                    np.minimum(blk, g[:, m_e - lo[k + 1], None] + q.astype(dt)[None, :],
                               out=blk)
        best += e_term(k) - np.asarray(off_k, dtype=dt)
        if k > 0:
            best += st.slack[k - 1, r0:r1 + 1, None]
        stored[k] = best
    return stored


def _forward(st: _Stages, ew: _EWindows, stored: list[np.ndarray]
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Decisions from the measured state: at each step the action minimising stage cost +
    interpolated S_{k+1} at the exact successor."""
    model, inputs, n = st.model, st.inputs, st.model.n
    fr, e_lo, t_lo = model.fridge, model.battery.e_lo_wh, model.t_lo_c
    unit = model.battery.charge_limit_wh
    tgl = st.tg.tolist()
    u_fr = np.zeros(n)
    u_s = np.zeros(n)
    fast = np.zeros(n, dtype=bool)
    feasible = True
    t_cur, e_cur = float(inputs.t_fr0_c), float(inputs.e_bat0_wh)
    th_l = np.asarray(inputs.t_house_c, dtype=float)[:n].tolist()
    idle = _idle_actions(model, inputs)
    for k in range(n):
        sn = stored[k + 1]
        r0n, r1n = st.rows[k + 1]
        t_next = (next_temperature_c(t_cur, 0, th_l[k], fr),
                  next_temperature_c(t_cur, 1, th_l[k], fr))
        t_pos = [_locate_t(tgl, tn, r0n, r1n) for tn in t_next]
        best_key = None
        choice = None
        for a in st.acts[k]:
            u = a[0]
            en, cost, short = successor(model, a, e_cur, k)
            viol = short / unit + max(t_lo - _TOL_T - t_next[u], 0.0)
            cost += _interp(sn, t_pos[u], (en - e_lo) / ew.step_wh - ew.lo[k + 1])
            key = (viol > 0.0, viol, cost)
            if best_key is None or key < best_key:
                best_key, choice = key, a
        if choice is None:  # no action passes the step limits on Gamma / discharge
            feasible = False
            choice = idle[k]
        else:
            feasible &= not best_key[0]
        u_fr[k], u_s[k], fast[k] = choice[0], choice[1], choice[2]
        e_cur = successor(model, choice, e_cur, k)[0]
        t_cur = t_next[choice[0]]
    return u_fr, u_s, fast, feasible


def _idle_actions(model: ControllerModel, inputs: HorizonInputs) -> list[Action]:
    """Per step, the action with both loads off in normal mode (whether or not it passes
    the step limits): what the forward pass takes where no action does."""
    unit = model.battery.charge_limit_wh
    normal = min(1.0, model.gamma_max) * unit
    pv = np.asarray(inputs.pv_wh, dtype=float)[:model.n].tolist()
    return [(0, 0, False, g, normal, 0.0, 0.0) for g in pv]


@dataclass
class _Pass:
    plan: Plan
    value_estimate: float
    n_states: int
    n_rows: int
    n_cols: int


def _run_pass(st: _Stages, ew: _EWindows) -> _Pass:
    model, inputs = st.model, st.inputs
    stored = _backward(st, ew)
    u_fr, u_s, fast, feasible = _forward(st, ew, stored)
    gamma, t_fr, e_bat, ok = simulate_model(model, inputs, u_fr, u_s, fast)
    r0, r1 = st.rows[0]
    t0, e0 = float(inputs.t_fr0_c), float(inputs.e_bat0_wh)
    v0 = _interp(stored[0], _locate_t(st.tg.tolist(), t0, r0, r1),
                 (e0 - model.battery.e_lo_wh) / ew.step_wh - ew.lo[0])
    v0 += model.weights.battery * e0 + float(sum(st.offsets))
    plan = Plan(
        u_fr=u_fr, u_s=u_s, gamma=gamma, t_fr_c=t_fr, e_bat_wh=e_bat,
        objective=objective(model, u_s, gamma, t_fr, e_bat),
        status=SolveStatus.OPTIMAL if feasible and bool(ok.all()) else SolveStatus.INFEASIBLE,
        gap=0.0,
    )
    return _Pass(plan, v0, sum(int(s.size) for s in stored), *stored[0].shape)


def _rank(p: _Pass) -> tuple[bool, float]:
    return (p.plan.status is not SolveStatus.OPTIMAL, p.plan.objective)


def solve_dp(model: ControllerModel, inputs: HorizonInputs, grid: DPGrid = DPGrid(),
             guide_path: np.ndarray | None = None) -> Plan:
    """Minimise the MPC objective by dynamic programming (see the module docstring).

    ``guide_path`` (battery energy at stages 0..N) centres the tube instead of a guide pass
    (see :class:`WarmDP`); it is ignored when ``grid.guide`` is None.

    Returns a Plan rolled out by ``simulate_model`` from the chosen decisions, with
    ``objective`` its exact J and ``info`` = {"value_estimate": V_0(T0, E0) from the grid
    of the pass that made the plan, "n_states": grid cells evaluated over all passes,
    "n_t", "n_e": rows and columns of the chosen pass at stage 0, "from_guide": 1 if the
    guide pass's plan was the best one, "n_passes": passes run, "refined": 1 if the
    refinement (``grid.refine``) improved the plan, "refine_gain": the decrease in J it
    brought}. ``status`` is "optimal",
    or "infeasible" if at some step no action respects the hard limits (the plan then
    takes the least violating action there).
    """
    t_start = time.perf_counter()
    _check(model, inputs)
    acts = _actions(model, inputs)  # the same for every pass: they do not depend on the grid
    st = _stages(model, inputs, grid, acts)
    if grid.guide is None:
        best = _run_pass(st, _full_windows(model, grid.e_step_wh, grid.max_e_cells))
        n_states, from_guide, n_passes = best.n_states, False, 1
    else:
        # a tube that binds (the plan runs along its edge) may hide a better plan: re-centre
        # it on a guide pass (if it followed a warm start), then on the plan, twice as wide
        passes: list[tuple[bool, _Pass]] = []  # (is the guide pass, pass)
        path, half, warm = guide_path, grid.tube_half_width_wh, guide_path is not None
        for _ in range(3):
            if path is None:
                passes.append((True, _guide_pass(model, inputs, grid, acts)))
                path = _battery_path(inputs, passes[-1][1].plan)
            windows = _tube_windows(model, grid.e_step_wh, half, path)
            tube = _run_pass(st, windows)
            passes.append((False, tube))
            tube_path = _battery_path(inputs, tube.plan)
            if not _binds(model, windows, tube_path):
                break
            if warm:
                path, warm = None, False
            else:
                path, half = tube_path, 2.0 * half
        from_guide, best = min(passes, key=lambda gp: _rank(gp[1]))
        n_states = sum(p.n_states for _, p in passes)
        n_passes = len(passes)
    plan = best.plan
    refined = None if grid.refine is None else refine_plan(model, inputs, plan, grid.refine,
                                                           acts)
    if refined is not None:
        plan = refined
    plan.solve_time_s = time.perf_counter() - t_start
    plan.info = {"value_estimate": best.value_estimate, "n_states": float(n_states),
                 "n_t": float(best.n_rows), "n_e": float(best.n_cols),
                 "from_guide": float(from_guide), "n_passes": float(n_passes),
                 "refined": float(refined is not None),
                 "refine_gain": best.plan.objective - plan.objective}
    return plan


def refine_plan(model: ControllerModel, inputs: HorizonInputs, plan: Plan,
                refine: RefineGrid = DEFAULT_REFINE,
                acts: list[list[Action]] | None = None) -> Plan | None:
    """``plan`` with its secondary schedule and charge modes re-solved on ``refine``'s
    battery grid and its compressor schedule kept (see ``refine``); None if that is not
    strictly better in exact J or ``plan`` is not feasible."""
    if plan.status is not SolveStatus.OPTIMAL:
        return None
    if acts is None:
        _check(model, inputs)
        acts = _actions(model, inputs)
    windows = _tube_windows(model, refine.e_step_wh, refine.half_width_wh,
                            _battery_path(inputs, plan))
    return refine_secondary(model, inputs, plan, acts, windows.lo, windows.hi,
                            windows.step_wh, windows.cells)


def _guide_pass(model: ControllerModel, inputs: HorizonInputs, grid: DPGrid,
                acts: list[list[Action]]) -> _Pass:
    assert grid.guide is not None
    g_t, g_e = grid.guide
    coarse = replace(grid, t_step_c=g_t, t_coarse_step_c=max(g_t, grid.t_coarse_step_c))
    return _run_pass(_stages(model, inputs, coarse, acts),
                     _full_windows(model, g_e, grid.max_e_cells))


def _battery_path(inputs: HorizonInputs, plan: Plan) -> np.ndarray:
    """E at stages 0..N: the measured energy, then the plan's."""
    return np.concatenate(([float(inputs.e_bat0_wh)], plan.e_bat_wh))


def _binds(model: ControllerModel, windows: _EWindows, path: np.ndarray) -> bool:
    """Whether the path comes within two cells of a tube edge that is not a battery limit."""
    x = (path - model.battery.e_lo_wh) / windows.step_wh
    lo, hi = windows.lo, windows.hi
    low = (lo > 0) & (x < lo + 2.0)
    high = (hi < windows.cells) & (x > hi - 2.0)
    return bool(np.any((low | high)[1:]))


class WarmDP:
    """``solve_dp`` for a closed loop: each solve centres its tube on the previous plan's
    battery path, one step on and offset to the measured energy, instead of running the
    guide pass (which costs about a third of a solve). The guide pass still runs for the
    first solve, after a solve without an optimal plan, and when the measured state is not
    what the previous plan predicted for this step (energy more than half a tube away, or
    the fridge more than ``max_t_offset_c`` away: the previous solve was not the last step's,
    e.g. while the supervisor held the safe default).
    ``cold`` solves without the warm start (for horizons that do not follow each other)."""

    max_t_offset_c = 0.5

    def __init__(self, model: ControllerModel, grid: DPGrid = DPGrid()):
        self.model, self.grid = model, grid
        self._last: Plan | None = None

    def __call__(self, inputs: HorizonInputs) -> Plan:
        plan = solve_dp(self.model, inputs, self.grid, self._guide(inputs))
        self._last = plan if plan.status is SolveStatus.OPTIMAL else None
        return plan

    def cold(self, inputs: HorizonInputs) -> Plan:
        return solve_dp(self.model, inputs, self.grid)

    def _guide(self, inputs: HorizonInputs) -> np.ndarray | None:
        last, m = self._last, self.model
        if last is None or self.grid.guide is None:
            return None
        e0 = float(inputs.e_bat0_wh)
        offset = e0 - float(last.e_bat_wh[0])
        if abs(offset) > self.grid.tube_half_width_wh / 2 or abs(
                float(inputs.t_fr0_c) - float(last.t_fr_c[0])) > self.max_t_offset_c:
            return None
        ahead = np.append(last.e_bat_wh[1:], last.e_bat_wh[-1]) + offset
        return np.concatenate(([e0], np.clip(ahead, m.battery.e_lo_wh, m.battery.e_hi_wh)))


def _locate_t(tgl: list[float], t: float, r0: int, r1: int) -> tuple[int, float]:
    """Local cell index and weight of temperature t in rows r0..r1 (clamped)."""
    i = min(max(bisect.bisect_right(tgl, t) - 1, r0), r1 - 1)
    wt = (t - tgl[i]) / (tgl[i + 1] - tgl[i])
    return i - r0, min(max(wt, 0.0), 1.0)


def _interp(v: np.ndarray, t_pos: tuple[int, float], x: float) -> float:
    """Bilinear interpolation of a stage array at (t_pos, local E cell position x); a
    position outside the array's columns (beyond rounding) is outside the pass: _BIG."""
    last = v.shape[1] - 1
    if x < -1e-6 or x > last + 1e-6:
        return _BIG
    i, wt = t_pos
    j = min(max(math.floor(x), 0), last - 1)
    we = min(max(x - j, 0.0), 1.0)
    row0 = lerp(float(v[i, j]), float(v[i, j + 1]), we)
    row1 = lerp(float(v[i + 1, j]), float(v[i + 1, j + 1]), we)
    return lerp(row0, row1, wt)
