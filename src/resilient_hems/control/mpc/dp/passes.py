"""The DP's passes: backward value iteration, then the forward pass from the measured state,
of the two-dimensional DP (fridge temperature and battery energy) and of the refinement
(battery energy alone, the compressor schedule fixed), each in numpy (``DPGrid.kernel =
"numpy"``) or in the compiled kernels (``kernels``, had through :func:`compiled`), which
compute the same numbers in the same order (``tests/unit/test_dp_kernels.py``); the rows a
pass visits (:func:`stages`), and the replay of a plan. See ``solver`` for the method.

The numpy passes are the solver as it shipped before the compiled kernels, kept as the
``kernel = "numpy"`` choice of ``DPGrid``: a reference the kernels are tested against (same
numbers, same order of operations) and a fallback that needs nothing compiled. Per stage
and compressor decision the 2-D pass gathers rows of S_{k+1}, then per action takes two
column slices (``solver``, "Speed"). Its cost is mostly per-call overhead: a stage is a
few dozen numpy calls on windows of about 45 x 320 cells. Note that it builds its
clipped-charge costs over the whole battery range (a 1 MWh battery takes ~400 MB); the
kernels work on the windows only.

The kernels are named here, not imported: importing them imports numba, which a process
that runs their C copy (``_ckernels.c``, built with the package) does without
(``KERNEL_SPEC``)."""

from __future__ import annotations

import bisect
import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from resilient_hems.control.mpc.dp import grid
from resilient_hems.control.mpc.dp.grid import (
    BIG,
    SNAP_1D,
    SNAP_2D,
    TOL_T,
    Action,
    ActionTable,
    DPGrid,
    EWindows,
    idle_actions,
    interp,
    interp_1d,
    locate_t,
    model_params,
    shift,
    successor,
    t_grid,
)
from resilient_hems.control.mpc.problem import ControllerModel, HorizonInputs, simulate_model
from resilient_hems.models.fridge import next_temperature_c
from resilient_hems.native import Kernels, KernelSpec, kernels

C_SOURCES = tuple(Path(__file__).resolve().parent / name
                  for name in ("_ckernels.c", "_ckernels_values.h"))
"""The C kernels' source (what ``setup.py`` compiles, and hashes into the module)."""
C_CONSTANTS = ("BIG", "TOL_E", "TOL_T", "EDGE", "CLIP_EPS")
"""``grid``'s constants that the C kernels have their own copy of."""


def _c_module_fits(mod: ModuleType) -> str | None:
    """Why the C module cannot stand in for ``kernels`` (None: it can): built from another
    source than the one beside it (an edit not rebuilt), or with other constants or
    parameter indices than ``grid``'s."""
    if all(p.exists() for p in C_SOURCES):
        sha = hashlib.sha256(b"".join(p.read_bytes() for p in C_SOURCES)).hexdigest()
        if getattr(mod, "SOURCE_SHA256", None) != sha:
            return f"was built from another version of {C_SOURCES[0].name}: rebuild it " \
                   "(pip install -e .)"
    if getattr(mod, "PAR_INDEX", None) != {name: getattr(grid, name) for name in grid.PAR_NAMES}:
        return "indexes model_params otherwise than grid.py"
    if getattr(mod, "CONSTANTS", None) != {name: getattr(grid, name) for name in C_CONSTANTS}:
        return "has other constants than grid.py"
    return None


KERNEL_SPEC = KernelSpec(
    what="the DP kernels", c_module="resilient_hems.control.mpc.dp._ckernels",
    jit_module="resilient_hems.control.mpc.dp.kernels",
    entry_points=("reachable_rows", "backward_2d", "forward_2d", "backward_1d", "forward_1d",
                  "rollout"),
    check=_c_module_fits)
"""The kernels: ``kernels``' entry points in C (``_ckernels.c``, the same numbers bit for
bit), else numba's JIT of ``kernels``."""


def compiled() -> Kernels:
    """The compiled kernels, obtained on first use (``native.kernels``: the C extension
    built with the package, else numba's JIT of ``kernels``). The numpy passes
    (``DPGrid.kernel = "numpy"``) need neither."""
    global _KERNELS
    if _KERNELS is None:
        _KERNELS = kernels(KERNEL_SPEC)
    return _KERNELS


_KERNELS: Kernels | None = None


def simulate_compiled(model: ControllerModel, inputs: HorizonInputs, u_fr: np.ndarray,
                      u_s: np.ndarray, fast: np.ndarray | None = None,
                      par: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``problem.simulate_model`` by the compiled roll-out (``kernels.rollout``): the
    same (gamma, t_fr, e_bat, feasible), bit for bit (``tests/unit/test_dp_kernels.py``),
    in microseconds rather than a few hundred of them. ``par`` is ``model_params(model)``
    if the caller has it."""
    n = len(u_fr)

    def f64(x: Any) -> np.ndarray:
        return np.ascontiguousarray(x, dtype=np.float64)

    gamma, t, e, ok = np.empty(n), np.empty(n), np.empty(n), np.empty(n, dtype=np.bool_)
    compiled().rollout(
        float(inputs.t_fr0_c), float(inputs.e_bat0_wh), f64(u_fr), f64(u_s),
        np.zeros(n, dtype=np.bool_) if fast is None else np.ascontiguousarray(fast, np.bool_),
        f64(inputs.pv_wh), f64(inputs.t_house_c), f64(inputs.secondary_wh),
        model_params(model) if par is None else par, gamma, t, e, ok)
    return gamma, t, e, ok


def replay(kernel: str) -> Callable[..., tuple[np.ndarray, ...]]:
    """How a pass replays a plan: ``simulate_model``, or with the kernels its compiled copy
    (the same numbers, ``simulate_compiled``)."""
    return simulate_model if kernel == "numpy" else simulate_compiled


@dataclass
class Stages:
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
    has_u: np.ndarray  # (n, 2): whether stage k has an action with u_fr = 0, 1
    offsets: list[float]  # O_k of the module docstring of solver


def stages(model: ControllerModel, inputs: HorizonInputs, grid: DPGrid, has_u: np.ndarray
           ) -> Stages:
    """The T grid of ``grid`` for these inputs, its successors and reachable rows."""
    n, w = model.n, model.weights
    t_house = np.asarray(inputs.t_house_c, dtype=float)[:n]
    sec_on = np.asarray(inputs.secondary_wh, dtype=float)[:n] > 0
    t0 = float(inputs.t_fr0_c)
    dt = np.dtype(grid.dtype)
    tg = t_grid(model, grid, max(t0, float(t_house.max())))
    nt = len(tg)
    tp = next_temperature_c(tg[None, None, :], np.arange(2.0)[None, :, None],
                            t_house[:, None, None], model.fridge)
    pos = np.clip(tp, tg[0], tg[-1])
    t_idx = np.clip(np.searchsorted(tg, pos, side="right") - 1, 0, nt - 2)
    t_wt = ((pos - tg[t_idx]) / (tg[t_idx + 1] - tg[t_idx])).astype(dt)
    t_ok = tp >= model.t_lo_c - TOL_T
    first_ok = np.where(t_ok.any(axis=2), t_ok.argmax(axis=2), nt)  # tp increases with T
    slack = (w.zeta * model.time_weights[:, None] * np.maximum(tg - model.t_hi_c, 0.0)
             ).astype(dt)
    # reachable rows per stage (closed under the dynamics)
    i0 = min(max(bisect.bisect_right(tg.tolist(), t0) - 1, 0), nt - 2)
    reach = reachable_rows if grid.kernel == "numpy" else compiled().reachable_rows
    rows = reach(t_idx, first_ok, has_u, i0)
    offsets = np.where(sec_on, -w.secondary * model.time_weights, 0.0).tolist()
    return Stages(model, inputs, dt, tg, t_idx, t_wt, first_ok, slack, rows, has_u, offsets)


def reachable_rows(t_idx: np.ndarray, first_ok: np.ndarray, has_u: np.ndarray, i0: int
                   ) -> np.ndarray:
    """Rows per stage closed under the dynamics: stage 0 is the cell of T0 (rows i0, i0+1),
    stage k+1 the hull of the successor cells of stage k's rows; (N+1, 2). The numpy
    passes' copy of ``kernels.reachable_rows`` (the same rows)."""
    n, nt = t_idx.shape[0], t_idx.shape[2]
    rows = np.empty((n + 1, 2), np.int64)
    rows[0] = i0, i0 + 1
    r0, r1 = i0, i0 + 1
    ok, has = first_ok.tolist(), has_u.tolist()
    for k in range(n):
        lo_i, hi_i = nt, -1
        for u in (0, 1):
            fr = max(r0, ok[k][u])
            if fr <= r1 and has[k][u]:
                lo_i = min(lo_i, int(t_idx[k, u, fr]))
                hi_i = max(hi_i, int(t_idx[k, u, r1]) + 1)
        if hi_i >= 0:
            r0, r1 = lo_i, hi_i
        rows[k + 1] = r0, r1
    return rows


def stage_layout(rows: np.ndarray, lo: np.ndarray, hi: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(base, n_rows, n_cols): stage k's values are the n_rows[k] x n_cols[k] row-major
    block at base[k] of one flat buffer."""
    n_rows = (rows[:, 1] - rows[:, 0] + 1).astype(np.int64)
    n_cols = (hi - lo + 1).astype(np.int64)
    base = np.zeros(len(n_rows) + 1, dtype=np.int64)
    base[1:] = np.cumsum(n_rows * n_cols)
    return base, n_rows, n_cols


Sweep = tuple[np.ndarray, np.ndarray, np.ndarray, bool, np.ndarray, int]
"""What both passes of the 2-D DP return: (u_fr, u_s, fast, feasible, the values of stage
0, the number of cells evaluated)."""


def sweep_2d_numpy(st: Stages, ew: EWindows, acts: list[list[Action]]) -> Sweep:
    """Both passes in numpy, on the actions as lists."""
    stored = _backward_2d(st, ew, acts)
    u_fr, u_s, fast, feasible = _forward_2d(st, ew, stored, acts)
    return u_fr, u_s, fast, feasible, stored[0], sum(int(s.size) for s in stored)


def sweep_2d_compiled(st: Stages, ew: EWindows, tab: ActionTable, par: np.ndarray) -> Sweep:
    """Both passes in the kernels: all stages' values in one flat buffer (``par`` is
    ``model_params`` of the stages' model)."""
    model, inputs, n = st.model, st.inputs, st.model.n
    lo, hi = ew.lo.astype(np.int64), ew.hi.astype(np.int64)
    rows = st.rows.astype(np.int64)
    base, n_rows, n_cols = stage_layout(rows, lo, hi)
    kern = compiled()
    vals = np.empty(int(base[-1]), dtype=st.dtype)
    scratch = (int(n_rows.max()), int(n_cols.max()))
    g = np.empty(scratch, dtype=st.dtype)
    kern.backward_2d(rows, st.first_ok.astype(np.int64), st.has_u,
                     st.t_idx.astype(np.int64), st.t_wt, st.slack,
                     np.asarray(st.offsets, dtype=np.float64), tab.start, tab.u_fr, tab.u_s,
                     tab.delta, tab.cost, ew.step_wh, ew.cells, lo, hi, par, SNAP_2D, base,
                     vals, g)
    u_fr, u_s, fast = np.zeros(n), np.zeros(n), np.zeros(n, dtype=bool)
    idle = np.asarray(inputs.pv_wh, dtype=np.float64)[:n]  # idle_actions' net
    normal = min(1.0, model.gamma_max) * model.battery.charge_limit_wh
    feasible = kern.forward_2d(
        float(inputs.t_fr0_c), float(inputs.e_bat0_wh),
        np.asarray(inputs.t_house_c, dtype=np.float64)[:n], st.tg, rows, lo, hi, ew.step_wh,
        base, vals, tab.start, tab.u_fr, tab.u_s, tab.fast, tab.net, tab.cap, tab.cost, idle,
        normal, par, u_fr, u_s, fast)
    stage0 = vals[base[0]:base[1]].reshape(int(n_rows[0]), int(n_cols[0]))
    return u_fr, u_s, fast, bool(feasible), stage0, int(vals.size)


def _landing(st: Stages, ew: EWindows, e_nodes: np.ndarray, k: int) -> np.ndarray:
    """The terms of S_k that depend only on the landing state, for stage k's window:
    -battery_w E (slack and O_k are added by the caller)."""
    lo, hi = ew.lo, ew.hi
    return (-st.model.weights.battery * e_nodes[lo[k]:hi[k] + 1]).astype(st.dtype)


def _gather_rows(st: Stages, sn: np.ndarray, dn: np.ndarray, k: int, u: int, fr: int, r1: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """S_{k+1} interpolated along T at the successors of rows fr..r1 under ``u`` (g), and
    its column differences (dg)."""
    il = st.t_idx[k, u, fr:r1 + 1] - st.rows[k + 1, 0]
    g = np.take(sn, il, axis=0)
    corr = np.take(dn, il, axis=0)
    corr *= st.t_wt[k, u, fr:r1 + 1, None]
    g += corr
    return g, g[:, 1:] - g[:, :-1]


def _relax(bsub: np.ndarray, buf: np.ndarray, g: np.ndarray, dg: np.ndarray,
           mm: int, f: float, j0: int, j1: int, c: float) -> None:
    """bsub[:, j0:j1] = min(bsub, c + S_{k+1} at columns j + mm + f)."""
    if j1 <= j0:
        return
    nr = bsub.shape[0]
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


def _relax_clipped(st: Stages, ew: EWindows, bsub: np.ndarray, g: np.ndarray,
                   clip_base: np.ndarray, clips: list[tuple[int, float]], k: int) -> None:
    """Cells whose charge is clipped at e_hi land on e_hi with Gamma = (e_hi - E)/(eta_c
    E_c); ``clips`` holds (first clipped column, secondary reward) per charging action."""
    lo, hi, m_e = ew.lo, ew.hi, ew.cells
    j_min = max(min(jc for jc, _ in clips), int(lo[k]))
    if j_min > hi[k]:
        return
    q = clip_base[j_min:hi[k] + 1].copy()
    q += [min([c for jc, c in clips if jc <= j] or [BIG]) for j in range(j_min, hi[k] + 1)]
    blk = bsub[:, j_min - lo[k]:]
    np.minimum(blk, g[:, m_e - lo[k + 1], None] + q.astype(st.dtype)[None, :], out=blk)


def _backward_2d(st: Stages, ew: EWindows, acts: list[list[Action]]) -> list[np.ndarray]:
    """S_k on every stage's window (``solver``'s docstring); cells outside a window are
    infeasible for the pass."""
    model, n, dt = st.model, st.model.n, st.dtype
    w, b = model.weights, model.battery
    he, m_e, lo, hi = ew.step_wh, ew.cells, ew.lo, ew.hi
    e_nodes = b.e_lo_wh + he * np.arange(m_e + 1)
    gamma_clip = (b.e_hi_wh - e_nodes) / (b.eta_charge * b.charge_limit_wh)
    clip_base = w.gamma * gamma_clip + w.fast * np.maximum(gamma_clip - 1.0, 0.0)
    stored: list[np.ndarray] = [np.empty((0, 0), dtype=dt)] * (n + 1)
    r0, r1 = st.rows[n]
    v = np.empty((r1 - r0 + 1, hi[n] - lo[n] + 1), dtype=dt)
    v[:] = _landing(st, ew, e_nodes, n)
    v += st.slack[n - 1, r0:r1 + 1, None]
    stored[n] = v
    for k in range(n - 1, -1, -1):
        r0, r1 = st.rows[k]
        sn = stored[k + 1]
        wn, wk = sn.shape[1], hi[k] - lo[k] + 1
        dn = sn[1:] - sn[:-1]
        best = np.full((r1 - r0 + 1, wk), BIG, dtype=dt)
        buf = np.empty_like(best)
        dm = int(lo[k] - lo[k + 1])
        reward = w.secondary * (n - k)
        clip_reaches = hi[k + 1] == m_e
        for u in (0, 1):
            fr = max(r0, st.first_ok[k, u])
            if not st.has_u[k][u] or fr > r1:
                continue
            g, dg = _gather_rows(st, sn, dn, k, u, fr, r1)
            bsub = best[fr - r0:]
            clips = []
            for a in acts[k]:
                if a.u_fr != u:
                    continue
                sh = shift(a.delta, he, dm, wk, wn, SNAP_2D)
                # the stage's offset O_k is subtracted once, below
                _relax(bsub, buf, g, dg, sh.whole, sh.frac, sh.first, sh.stop, a.cost)
                if sh.cells > 0.0 and clip_reaches:
                    clips.append((max(0, math.ceil(m_e - sh.cells - 1e-12)), -reward * a.u_s))
            if clips:
                _relax_clipped(st, ew, bsub, g, clip_base, clips, k)
        best += _landing(st, ew, e_nodes, k) - np.asarray(st.offsets[k], dtype=dt)
        if k > 0:
            best += st.slack[k - 1, r0:r1 + 1, None]
        stored[k] = best
    return stored


def _forward_2d(st: Stages, ew: EWindows, stored: list[np.ndarray], acts: list[list[Action]]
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
    idle = idle_actions(model, inputs)
    for k in range(n):
        sn = stored[k + 1]
        r0n, r1n = st.rows[k + 1]
        t_next = (next_temperature_c(t_cur, 0, th_l[k], fr),
                  next_temperature_c(t_cur, 1, th_l[k], fr))
        t_pos = [locate_t(tgl, tn, r0n, r1n) for tn in t_next]
        best_key = None
        choice = None
        for a in acts[k]:
            en, cost, short = successor(model, a, e_cur, k)
            viol = short / unit + max(t_lo - TOL_T - t_next[a.u_fr], 0.0)
            cost += interp(sn, t_pos[a.u_fr], (en - e_lo) / ew.step_wh - ew.lo[k + 1])
            key = (viol > 0.0, viol, cost)
            if best_key is None or key < best_key:
                best_key, choice = key, a
        if choice is None:  # no action passes the step limits on Gamma / discharge
            feasible = False
            choice = idle[k]
        else:
            feasible &= not best_key[0]
        u_fr[k], u_s[k], fast[k] = choice.u_fr, choice.u_s, choice.fast
        e_cur = successor(model, choice, e_cur, k)[0]
        t_cur = t_next[choice.u_fr]
    return u_fr, u_s, fast, feasible


def sweep_1d_compiled(model: ControllerModel, inputs: HorizonInputs, tab: ActionTable,
                      lo: np.ndarray, hi: np.ndarray, he: float, cells: int,
                      u_fr: np.ndarray | None = None) -> tuple[np.ndarray | None, np.ndarray]:
    """The refinement's passes in the kernels with compressor schedule ``u_fr`` (default:
    off) on the E windows lo, hi of the grid e_lo + he * c, c = 0..cells: (u_s, fast), u_s
    None where :func:`sweep_1d_numpy` gives up."""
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


def sweep_1d_numpy(model: ControllerModel, inputs: HorizonInputs, acts: list[list[Action]],
                   lo: np.ndarray, hi: np.ndarray, he: float, cells: int
                   ) -> tuple[np.ndarray | None, np.ndarray]:
    """The refinement's passes in numpy, on each stage's actions that share the plan's
    compressor decision: (u_s, fast), u_s None where a step has no action with a finite
    value."""
    return _forward_1d(model, inputs, acts, _backward_1d(model, acts, lo, hi, he, cells), lo,
                       he)


def _backward_1d(model: ControllerModel, acts: list[list[Action]], lo: np.ndarray,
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


def _forward_1d(model: ControllerModel, inputs: HorizonInputs, acts: list[list[Action]],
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
            total = cost - w.battery * en + interp_1d(vn, (en - e_lo) / he - lo[k + 1])
            if total < best:
                best, choice, e_next = total, a, en
        if choice is None or best >= BIG / 2:
            return None, fast
        u_s[k], fast[k] = choice.u_s, choice.fast
        e_cur = e_next
    return u_s, fast


