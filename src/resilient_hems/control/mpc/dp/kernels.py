"""The DP's passes as compiled loops (numba, cached on disk): the backward and forward passes
of the two-dimensional DP and of the refinement (see ``solver``).

They compute exactly what the numpy passes compute (``passes``), element by element in the
same order and the same float type: a stage's S_{k+1} is interpolated along T per row
(g = S[i] + (S[i+1] - S[i]) w), then each action relaxes
``best[i, j] = min(best[i, j], ((g[i, j+m+1] - g[i, j+m]) f + g[i, j+m]) + c)`` over its
columns, f and c rounded to the value type first as numpy does with a Python scalar, ties
resolved as np.minimum does; no fused multiply-adds (numba's default, no fastmath). Loops
index their arrays from 0 through slices, which lets LLVM vectorise them. What changes is
the cost: one call per pass instead of a few dozen numpy calls per stage, no temporaries,
and the clipped-charge costs computed per column of a window rather than over the whole
battery range (so a tube pass needs the same memory for any battery).
``tests/unit/test_dp_kernels.py`` checks plans and values against the numpy passes bit for
bit, and the kernels' battery and fridge steps against ``models.battery.bus_step_wh`` and
``models.fridge.next_temperature_c``.

The entry points release the GIL (``nogil``), so the closed loop's deadline watcher can run
while a pass does. The passes do not call this module's functions directly, nor import it:
they run its C copy, ``_ckernels.c`` (the same operations in the same float types, built
with the package by ``setup.py``: a process that runs it never imports numba, about 100 MB
less memory), and fall back to these, numba's JIT, if it is not built (``passes.compiled``,
``resilient_hems.native``). ``tests/unit/test_dp_aot.py`` checks every entry point's
outputs against the C copy's bit for bit, so an edit here needs the same edit there. Under
the JIT the first call in a fresh environment compiles (a few seconds, once per machine:
numba writes the machine code next to this module, or under ``NUMBA_CACHE_DIR``); later
processes load it (``compile_report`` tells which happened; ``solver.warm_up_kernels``
does it before a closed loop starts).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from resilient_hems.control.mpc.dp.grid import (
    BIG,
    CLIP_EPS,
    DIS_LIM,
    E_HI,
    E_LO,
    E_ON,
    EDGE,
    ETA_C,
    ETA_D,
    ETA_INV,
    FR_A,
    FR_B,
    FR_D,
    G_MAX,
    G_MIN,
    T_LO,
    TOL_E,
    TOL_T,
    UNIT,
    W_BAT,
    W_FAST,
    W_GAM,
    W_SEC,
)

# ---- shared steps ------------------------------------------------------------------------


@njit(cache=True)
def successor(e, net, cap, cost, u_s, k, n, par):  # pragma: no cover - compiled
    """(E', cost, shortfall): ``grid.successor`` with ``bus_step_wh`` written out in the
    same operations (charge capped by the headroom to e_hi; a deficit drawn in full)."""
    eta_c, eta_d = par[ETA_C], par[ETA_D]
    if net >= 0:
        headroom = max(par[E_HI] - e, 0.0) / eta_c
        charge = max(min(net, headroom, cap), 0.0)
        e_next = e + eta_c * charge - 0.0 / eta_d
        if charge < min(net, cap):
            gamma = charge / par[UNIT]
            cost = (par[W_GAM] * gamma + par[W_FAST] * max(gamma - 1.0, 0.0)
                    - par[W_SEC] * (n - k) * u_s)
        return e_next, cost, 0.0
    e_next = e + eta_c * 0.0 - (-net) / eta_d
    return e_next, cost, max(par[E_LO] - TOL_E - e_next, 0.0)


@njit(cache=True)
def next_temperature(t, u, t_house, par):  # pragma: no cover - compiled
    """``models.fridge.next_temperature_c`` for a scalar state and an int decision."""
    return par[FR_A] * t + par[FR_B] * u + par[FR_D] * t_house


@njit(cache=True)
def _lerp(a, b, f):  # pragma: no cover - compiled
    return b if f == 1.0 else a + f * (b - a)


@njit(cache=True)
def _interp_2d(vals, base, n_cols, i, wt, x):  # pragma: no cover - compiled
    """``grid.interp`` on the block at ``base`` (n_cols wide), local row i, weight wt."""
    last = n_cols - 1
    if x < -EDGE or x > last + EDGE:
        return BIG
    j = min(max(math.floor(x), 0), last - 1)
    we = min(max(x - j, 0.0), 1.0)
    o0 = base + i * n_cols + j
    o1 = o0 + n_cols
    row0 = _lerp(float(vals[o0]), float(vals[o0 + 1]), we)
    row1 = _lerp(float(vals[o1]), float(vals[o1 + 1]), we)
    return _lerp(row0, row1, wt)


@njit(cache=True)
def _interp_1d(vals, base, n_cols, x):  # pragma: no cover - compiled
    last = n_cols - 1
    if x < -EDGE or x > last + EDGE or last < 1:
        return BIG
    j = min(max(math.floor(x), 0), last - 1)
    f = min(max(x - j, 0.0), 1.0)
    return _lerp(vals[base + j], vals[base + j + 1], f)


@njit(cache=True)
def _shift(delta, he, dm, wk, wn, snap):  # pragma: no cover - compiled
    """``grid.shift``: (cells, whole, frac, first, stop)."""
    s = delta / he
    if abs(s - np.rint(s)) < snap:
        s = np.rint(s)
    m = math.floor(s)
    f = s - m
    whole = m + dm
    return s, whole, f, max(0, -whole), min(wk, wn - whole - (1 if f > 0.0 else 0))


# ---- the two-dimensional DP --------------------------------------------------------------


@njit(cache=True)
def reachable_rows(t_idx, first_ok, has_u, i0):  # pragma: no cover - compiled
    """Rows per stage closed under the dynamics: stage 0 is the cell of T0 (rows i0, i0+1),
    stage k+1 the hull of the successor cells of stage k's rows (``passes.stages``)."""
    n, nt = t_idx.shape[0], t_idx.shape[2]
    rows = np.empty((n + 1, 2), np.int64)
    rows[0, 0], rows[0, 1] = i0, i0 + 1
    for k in range(n):
        r0, r1 = rows[k, 0], rows[k, 1]
        lo_i, hi_i = nt, -1
        for u in range(2):
            fr = max(r0, first_ok[k, u])
            if fr <= r1 and has_u[k, u]:
                lo_i = min(lo_i, t_idx[k, u, fr])
                hi_i = max(hi_i, t_idx[k, u, r1] + 1)
        if hi_i >= 0:
            rows[k + 1, 0], rows[k + 1, 1] = lo_i, hi_i
        else:
            rows[k + 1, 0], rows[k + 1, 1] = r0, r1
    return rows



@njit(cache=True)
def _gather_rows(vals, bn, wn, t_idx, t_wt, k, u, fr, r1, r0n, g):  # pragma: no cover
    """g: S_{k+1} interpolated along T at the successors of rows fr..r1 under u."""
    for ii in range(r1 - fr + 1):
        il = t_idx[k, u, fr + ii] - r0n
        wt = t_wt[k, u, fr + ii]
        lower = vals[bn + il * wn:bn + (il + 1) * wn]
        upper = vals[bn + (il + 1) * wn:bn + (il + 2) * wn]
        gi = g[ii]
        for j in range(wn):
            gi[j] = lower[j] + (upper[j] - lower[j]) * wt


@njit(cache=True)
def _relax(vals, row0, wk, nsub, g, whole, f, first, stop, c, cast):  # pragma: no cover
    """best[i, j] = min(best[i, j], c + S_{k+1} at column j + whole + f), rows from row0;
    on a tie the candidate, as np.minimum(best, candidate). The column difference
    g[j + 1] - g[j] is numpy's dg, formed where it is used."""
    cast[0] = f
    f_ = cast[0]
    cast[0] = c
    c_ = cast[0]
    n = stop - first
    if n <= 0:
        return
    for ii in range(nsub):
        dst = vals[row0 + ii * wk + first:row0 + ii * wk + stop]
        src = g[ii, first + whole:stop + whole]
        if f > 0.0:
            nxt = g[ii, first + whole + 1:stop + whole + 1]
            if c != 0.0:
                for j in range(n):
                    v = ((nxt[j] - src[j]) * f_ + src[j]) + c_
                    d = dst[j]
                    dst[j] = d if d < v else v
            else:
                for j in range(n):
                    v = (nxt[j] - src[j]) * f_ + src[j]
                    d = dst[j]
                    dst[j] = d if d < v else v
        elif c != 0.0:
            for j in range(n):
                v = src[j] + c_
                d = dst[j]
                dst[j] = d if d < v else v
        else:
            for j in range(n):
                v = src[j]
                d = dst[j]
                dst[j] = d if d < v else v


@njit(cache=True)
def _relax_clipped(vals, row0, wk, nsub, g, col, clip_jc, clip_c, n_clips, j_min, j_max,
                   lo_k, he, par, cast):  # pragma: no cover - compiled
    """Columns j_min..j_max whose charge is clipped at e_hi: they land on e_hi (column
    ``col`` of g) with Gamma = (e_hi - E)/(eta_c E_c) and the least secondary term of the
    actions clipped there."""
    denom = par[ETA_C] * par[UNIT]
    for j in range(j_min, j_max + 1):
        mc = BIG
        found = False
        for ci in range(n_clips):
            if clip_jc[ci] <= j and (not found or clip_c[ci] < mc):
                mc = clip_c[ci]
                found = True
        gc = (par[E_HI] - (par[E_LO] + he * j)) / denom
        cast[0] = (par[W_GAM] * gc + par[W_FAST] * max(gc - 1.0, 0.0)) + mc
        q = cast[0]
        for ii in range(nsub):
            o = row0 + ii * wk + (j - lo_k)
            v = g[ii, col] + q
            d = vals[o]
            vals[o] = d if d < v else v


@njit(cache=True)
def _landing(vals, bk, nr, wk, lo_k, he, offset, slack, k, r0, par, col
             ):  # pragma: no cover - compiled
    """Add the landing-state terms of S_k: (-battery_w E - O_k), then the slack of the row
    (``col``: scratch of the value type, at least wk long)."""
    col[0] = offset
    off = col[0]
    for j in range(wk):
        col[j] = -par[W_BAT] * (par[E_LO] + he * (lo_k + j))
    for j in range(wk):
        col[j] = col[j] - off
    for i in range(nr):
        row = vals[bk + i * wk:bk + (i + 1) * wk]
        for j in range(wk):
            row[j] = row[j] + col[j]
        if k > 0:
            sl = slack[k - 1, r0 + i]
            for j in range(wk):
                row[j] = row[j] + sl


@njit(cache=True, nogil=True)
def backward_2d(rows, first_ok, has_u, t_idx, t_wt, slack, offsets, a_start, a_u, a_us,
                a_delta, a_cost, he, m_e, lo, hi, par, snap, base, vals, g
                ):  # pragma: no cover - compiled
    """S_k of every stage into ``vals`` (layout of ``stage_layout``); g is scratch of at
    least (rows, columns) of the largest stage."""
    n = lo.shape[0] - 1
    cast = np.empty(1, vals.dtype)
    col = np.empty(g.shape[1], vals.dtype)
    clip_jc = np.empty(a_u.shape[0] + 1, np.int64)
    clip_c = np.empty(a_u.shape[0] + 1, np.float64)
    r0, r1 = rows[n, 0], rows[n, 1]
    wn = hi[n] - lo[n] + 1
    for o in range(base[n], base[n + 1]):
        vals[o] = 0.0
    _landing(vals, base[n], r1 - r0 + 1, wn, lo[n], he, 0.0, slack, n, r0, par, col)
    for k in range(n - 1, -1, -1):
        r0, r1 = rows[k, 0], rows[k, 1]
        r0n = rows[k + 1, 0]
        wk, wn = hi[k] - lo[k] + 1, hi[k + 1] - lo[k + 1] + 1
        bk, bn = base[k], base[k + 1]
        cast[0] = BIG
        big = cast[0]
        for o in range(bk, bn):
            vals[o] = big
        dm = lo[k] - lo[k + 1]
        reward = par[W_SEC] * (n - k)
        clip_reaches = hi[k + 1] == m_e
        for u in range(2):
            fr = max(r0, first_ok[k, u])
            if not has_u[k, u] or fr > r1:
                continue
            nsub = r1 - fr + 1
            _gather_rows(vals, bn, wn, t_idx, t_wt, k, u, fr, r1, r0n, g)
            row0 = bk + (fr - r0) * wk
            n_clips = 0
            for ai in range(a_start[k], a_start[k + 1]):
                if a_u[ai] != u:
                    continue
                s, whole, f, first, stop = _shift(a_delta[ai], he, dm, wk, wn, snap)
                # the stage's offset O_k is subtracted once, in _landing
                _relax(vals, row0, wk, nsub, g, whole, f, first, stop, a_cost[ai], cast)
                if s > 0.0 and clip_reaches:
                    clip_jc[n_clips] = max(0, math.ceil(m_e - s - CLIP_EPS))
                    clip_c[n_clips] = -reward * a_us[ai]
                    n_clips += 1
            if n_clips > 0:
                j_min = max(clip_jc[:n_clips].min(), lo[k])
                if j_min <= hi[k]:
                    _relax_clipped(vals, row0, wk, nsub, g, m_e - lo[k + 1], clip_jc, clip_c,
                                   n_clips, j_min, hi[k], lo[k], he, par, cast)
        _landing(vals, bk, r1 - r0 + 1, wk, lo[k], he, offsets[k], slack, k, r0, par, col)


@njit(cache=True)
def _locate_t(tg, t, r0, r1):  # pragma: no cover - compiled
    i = min(max(np.searchsorted(tg, t, side="right") - 1, r0), r1 - 1)
    wt = (t - tg[i]) / (tg[i + 1] - tg[i])
    return i - r0, min(max(wt, 0.0), 1.0)


@njit(cache=True, nogil=True)
def forward_2d(t0, e0, t_house, tg, rows, lo, hi, he, base, vals, a_start, a_u, a_us,
               a_fast, a_net, a_cap, a_cost, idle_net, normal_cap, par, u_fr, u_s, fast
               ):  # pragma: no cover - compiled
    """``passes``' 2-D forward pass: fills u_fr, u_s, fast; returns whether every step had an action
    within the hard limits."""
    n = lo.shape[0] - 1
    feasible = True
    t_cur, e_cur = t0, e0
    unit, e_lo, t_lo = par[UNIT], par[E_LO], par[T_LO]
    for k in range(n):
        r0n, r1n = rows[k + 1, 0], rows[k + 1, 1]
        wn = hi[k + 1] - lo[k + 1] + 1
        tn0 = next_temperature(t_cur, 0, t_house[k], par)
        tn1 = next_temperature(t_cur, 1, t_house[k], par)
        i0, w0 = _locate_t(tg, tn0, r0n, r1n)
        i1, w1 = _locate_t(tg, tn1, r0n, r1n)
        choice = -1
        b_flag, b_viol, b_cost = False, 0.0, 0.0
        for ai in range(a_start[k], a_start[k + 1]):
            en, cost, short = successor(e_cur, a_net[ai], a_cap[ai], a_cost[ai], a_us[ai], k,
                                        n, par)
            on = a_u[ai] == 1
            viol = short / unit + max(t_lo - TOL_T - (tn1 if on else tn0), 0.0)
            x = (en - e_lo) / he - lo[k + 1]
            cost += _interp_2d(vals, base[k + 1], wn, i1 if on else i0, w1 if on else w0, x)
            flag = viol > 0.0
            if choice < 0:
                better = True
            elif flag != b_flag:
                better = b_flag
            elif viol != b_viol:
                better = viol < b_viol
            else:
                better = cost < b_cost
            if better:
                choice, b_flag, b_viol, b_cost = ai, flag, viol, cost
        if choice < 0:  # no action passes the step limits on Gamma / discharge
            feasible = False
            e_cur = successor(e_cur, idle_net[k], normal_cap, 0.0, 0, k, n, par)[0]
            t_cur = tn0
            continue
        feasible = feasible and not b_flag
        u_fr[k], u_s[k], fast[k] = a_u[choice], a_us[choice], a_fast[choice]
        e_cur = successor(e_cur, a_net[choice], a_cap[choice], a_cost[choice], a_us[choice],
                          k, n, par)[0]
        t_cur = tn1 if a_u[choice] == 1 else tn0
    return feasible


# ---- the refinement (one-dimensional, float64) -------------------------------------------


@njit(cache=True, nogil=True)
def backward_1d(a_start, a_u, a_us, a_delta, a_cost, plan_u_fr, lo, hi, he, cells, par, snap,
                base, vals):  # pragma: no cover - compiled
    """The refinement's V_k on every stage's window into ``vals`` (stage k at base[k]), using
    the actions that share the plan's compressor decision; False if a stage has none."""
    n = lo.shape[0] - 1
    e_lo, e_hi = par[E_LO], par[E_HI]
    w_bat, denom = par[W_BAT], par[ETA_C] * par[UNIT]
    width = (hi - lo).max() + 1
    vn, dvn = np.empty(width), np.empty(width)  # V_{k+1} and its differences, as numpy's
    for o in range(base[n], base[n + 1]):
        vals[o] = 0.0
    for k in range(n - 1, -1, -1):
        bk, bn = base[k], base[k + 1]
        wk, wn = hi[k] - lo[k] + 1, hi[k + 1] - lo[k + 1] + 1
        dm = lo[k] - lo[k + 1]
        vn[:wn] = vals[bn:bn + wn]
        for j in range(wn - 1):
            dvn[j] = vn[j + 1] - vn[j]
        best = vals[bk:bk + wk]
        best[:] = BIG
        top = hi[k + 1] == cells
        n_used = 0
        for ai in range(a_start[k], a_start[k + 1]):
            if a_u[ai] != plan_u_fr[k]:
                continue
            n_used += 1
            s, whole, f, first, stop = _shift(a_delta[ai], he, dm, wk, wn, snap)
            c = a_cost[ai] - w_bat * a_delta[ai]  # -battery_w E' less -battery_w E, below
            m = stop - first  # slices, so that the loops index from 0 (and vectorise)
            dst, src, dsrc = (best[first:stop], vn[first + whole:stop + whole],
                              dvn[first + whole:stop + whole])
            if f > 0.0:
                for j in range(m):
                    v = (dsrc[j] * f + src[j]) + c
                    d = dst[j]
                    dst[j] = d if d < v else v
            else:
                for j in range(m):
                    v = src[j] + c
                    d = dst[j]
                    dst[j] = d if d < v else v
            if s > 0.0 and top:  # clipped charges land on e_hi
                jc = max(math.ceil(cells - s - CLIP_EPS), lo[k])
                tail = vn[cells - lo[k + 1]] - par[W_SEC] * (n - k) * a_us[ai]
                for j in range(jc, hi[k] + 1):
                    node = e_lo + he * j
                    gc = (e_hi - node) / denom
                    q = (par[W_GAM] * gc + par[W_FAST] * max(gc - 1.0, 0.0)
                         - w_bat * (e_hi - node)) + tail
                    d = best[j - lo[k]]
                    best[j - lo[k]] = d if d < q else q
        if n_used == 0:
            return False
        for j in range(wk):
            best[j] = best[j] - w_bat * (e_lo + he * (lo[k] + j))
    return True


@njit(cache=True, nogil=True)
def forward_1d(e0, a_start, a_u, a_us, a_fast, a_net, a_cap, a_cost, plan_u_fr, lo, hi, he,
               base, vals, par, u_s, fast):  # pragma: no cover - compiled
    """The refinement's forward pass: fills u_s and fast; False where a step has no action
    with a finite value (the refinement then gives up)."""
    n = lo.shape[0] - 1
    e_cur = e0
    for k in range(n):
        wn = hi[k + 1] - lo[k + 1] + 1
        best, choice, e_next = BIG, -1, e_cur
        for ai in range(a_start[k], a_start[k + 1]):
            if a_u[ai] != plan_u_fr[k]:
                continue
            en, cost, short = successor(e_cur, a_net[ai], a_cap[ai], a_cost[ai], a_us[ai], k,
                                        n, par)
            if short > 0.0:
                continue
            total = cost - par[W_BAT] * en + _interp_1d(vals, base[k + 1], wn,
                                                        (en - par[E_LO]) / he - lo[k + 1])
            if total < best:
                best, choice, e_next = total, ai, en
        if choice < 0 or best >= BIG / 2:
            return False
        u_s[k], fast[k] = a_us[choice], a_fast[choice]
        e_cur = e_next
    return True


# ---- a plan's roll-out ---------------------------------------------------------------------


@njit(cache=True, nogil=True)
def rollout(t0, e0, u_fr, u_s, fast, pv, t_house, secondary, par, gamma, t_out, e_out, ok
            ):  # pragma: no cover - compiled
    """``problem.simulate_model`` in the same operations (into gamma, t_out, e_out, ok)."""
    unit, eta_c, eta_d = par[UNIT], par[ETA_C], par[ETA_D]
    t_prev, e_prev = t0, e0
    for k in range(u_fr.shape[0]):
        load = u_fr[k] * par[E_ON] + u_s[k] * secondary[k]
        net = pv[k] - load / par[ETA_INV]
        cap = (par[G_MAX] if fast[k] else min(1.0, par[G_MAX])) * unit
        if net >= 0:
            headroom = max(par[E_HI] - e_prev, 0.0) / eta_c
            charge = max(min(net, headroom, cap), 0.0)
            e_prev = e_prev + eta_c * charge - 0.0 / eta_d
            gamma[k] = charge / unit
            ok[k] = True
        else:
            e_prev = e_prev + eta_c * 0.0 - (-net) / eta_d
            gamma[k] = net / unit
            ok[k] = (e_prev >= par[E_LO] - 1e-9 and gamma[k] >= par[G_MIN] - 1e-12
                     and -net <= par[DIS_LIM] + 1e-9)
        t_prev = par[FR_A] * t_prev + par[FR_B] * u_fr[k] + par[FR_D] * t_house[k]
        ok[k] = ok[k] and t_prev >= par[T_LO] - 1e-9
        t_out[k], e_out[k] = t_prev, e_prev


KERNELS = {"reachable_rows": reachable_rows, "backward_2d": backward_2d, "forward_2d": forward_2d,
           "backward_1d": backward_1d, "forward_1d": forward_1d, "rollout": rollout}
"""The entry points (each compiles its helpers)."""


def compile_report() -> dict[str, Any]:
    """Per entry point: signatures compiled or loaded in this process, cache hits (loaded
    from disk) and misses (compiled here), and where the cache lives."""
    out: dict[str, Any] = {}
    for name, fn in KERNELS.items():
        st = fn.stats
        out[name] = {"signatures": len(fn.signatures),
                     "cache_hits": int(sum(st.cache_hits.values())),
                     "cache_misses": int(sum(st.cache_misses.values())),
                     "cache_path": st.cache_path}
    return out

