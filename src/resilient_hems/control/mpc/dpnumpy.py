"""The two-dimensional DP's backward and forward passes in numpy: per stage and compressor
decision a row gather of S_{k+1}, then per action two column slices (see ``dp``, "Speed").

This is the solver as it shipped before the compiled kernels (``dpkernels``), kept as the
``kernel = "numpy"`` choice of ``DPGrid``: a reference the kernels are tested against (same
numbers, same order of operations) and a fallback that needs nothing compiled. Its cost is
mostly per-call overhead: a stage is a few dozen numpy calls on windows of about 45 x 320
cells. Note that it builds its clipped-charge costs over the whole battery range (a 1 MWh
battery takes ~400 MB); the kernels work on the windows only."""

from __future__ import annotations

import math

import numpy as np

from resilient_hems.control.mpc.dpcore import BIG, SNAP_2D, TOL_T, Action, shift, successor
from resilient_hems.control.mpc.dpgrid import EWindows, Stages, idle_actions, interp, locate_t
from resilient_hems.models.fridge import next_temperature_c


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


def backward(st: Stages, ew: EWindows, acts: list[list[Action]]) -> list[np.ndarray]:
    """S_k on every stage's window (``dp``'s docstring); cells outside a window are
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


def forward(st: Stages, ew: EWindows, stored: list[np.ndarray], acts: list[list[Action]]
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
