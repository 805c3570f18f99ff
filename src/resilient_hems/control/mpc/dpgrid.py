"""The dynamic programme's grid and what every pass shares: ``DPGrid`` (the settings), the
temperature nodes, the actions of every stage, the temperature successors of the rows and
the reachable rows (``Stages``), and the battery windows of a pass (``EWindows``: the
whole range, or a tube around a battery path). See ``dp`` for the method.

Only windows are ever stored: a pass holds, per stage, the columns lo[k]..hi[k] of the
global E grid ``e_lo + step_wh * c``, never an array over the whole battery range, so a
tube pass costs the same for any battery size; the full-range (guide) pass has at most
``max_e_cells`` columns, its spacing widened for a larger battery (``guide_e_step_wh`` in a
plan's info says which spacing it used)."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from resilient_hems.control.mpc.dpcore import (
    BIG,
    EDGE,
    TOL_E,
    TOL_G,
    TOL_T,
    Action,
    ActionTable,
    compiled,
    lerp,
)
from resilient_hems.control.mpc.problem import ControllerModel, HorizonInputs
from resilient_hems.control.mpc.refine import DEFAULT_REFINE, RefineGrid
from resilient_hems.models.fridge import next_temperature_c

Kernel = Literal["numba", "numpy"]
"""How a pass runs: compiled loops (``dpkernels``, the default) or the numpy slicing of
``dpnumpy``; both compute the same numbers in the same order."""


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
    range. A full-range pass (the guide, or ``guide = None``) widens its spacing where more
    than ``max_e_cells`` cells would be needed, so no battery grows the grid without bound.
    ``dtype`` is the float type of the value arrays: float32 is about twice as fast and,
    with the offsets described in ``dp``, resolves the objective to ~1e-4 near good
    states. ``refine`` re-solves the secondary schedule and charge modes of the plan on a
    fine battery grid with its compressor schedule fixed (``refine``); None skips it.
    ``kernel`` chooses compiled loops or numpy slicing (:data:`Kernel`).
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
    kernel: Kernel = "numba"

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
        if self.kernel not in ("numba", "numpy"):
            raise ValueError(f"DPGrid.kernel must be 'numba' or 'numpy', got {self.kernel!r}")


DEFAULT_GRID = DPGrid()
"""The shipped grid."""


def t_grid(model: ControllerModel, grid: DPGrid, top: float) -> np.ndarray:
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


def check(model: ControllerModel, inputs: HorizonInputs) -> None:
    """Refuse weights under which spilling PV can beat storing it, and short inputs."""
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


_SLOTS = np.array([(u_fr, u_s, fast) for u_fr in (0, 1) for u_s in (0, 1) for fast in (0, 1)])
"""(u_fr, u_s, fast) of the up to eight actions of a step, in the order a stage lists them."""


def action_table(model: ControllerModel, inputs: HorizonInputs) -> ActionTable:
    """The distinct actions of every stage that pass the step limits on Gamma: both loads
    on or off (the secondary only where there is demand), a deficit drawn from the battery
    (if within gamma_min and the discharge cap), a surplus charged in normal mode and, where
    it exceeds the normal cap, also in fast mode (per-element the same arithmetic as a
    scalar loop over steps and slots, vectorised)."""
    w, n, unit = model.weights, model.n, model.battery.charge_limit_wh
    normal = min(1.0, model.gamma_max) * unit
    fast_cap = model.gamma_max * unit
    b = model.battery
    pv = np.asarray(inputs.pv_wh, dtype=float)[:n, None]
    sec = np.asarray(inputs.secondary_wh, dtype=float)[:n, None]
    u_fr, u_s, fast = (_SLOTS[None, :, i] for i in range(3))
    load = u_fr * model.fridge.energy_on_wh + u_s * sec
    net = pv - load / model.eta_inverter
    deficit = net < 0
    charged = np.where(fast == 1, np.minimum(net, fast_cap), np.minimum(net, normal))
    gamma = np.where(deficit, net / unit, charged / unit)
    delta = np.where(deficit, net / b.eta_discharge, b.eta_charge * charged)
    reward = w.secondary * (n - np.arange(n))[:, None]
    cost = w.gamma * gamma + w.fast * np.maximum(gamma - 1.0, 0.0) - reward * u_s
    ok_deficit = ~((gamma < model.gamma_min - TOL_G) | (-net > b.discharge_limit_wh + TOL_E))
    valid = ((u_s == 0) | (sec > 0)) & np.where(
        deficit, (fast == 0) & ok_deficit, (fast == 0) | ((net > normal) & (fast_cap > normal)))
    start = np.zeros(n + 1, dtype=np.int64)
    start[1:] = np.cumsum(valid.sum(axis=1))
    shape = valid.shape
    return ActionTable(
        start, np.broadcast_to(u_fr, shape)[valid].astype(np.int64),
        np.broadcast_to(u_s, shape)[valid].astype(np.int64),
        np.broadcast_to(fast, shape)[valid].astype(np.bool_), net[valid],
        np.where(fast == 1, fast_cap, normal).repeat(n, axis=0)[valid], delta[valid],
        cost[valid])


def actions(model: ControllerModel, inputs: HorizonInputs) -> list[list[Action]]:
    """:func:`action_table` as lists of :class:`Action` per stage."""
    return action_table(model, inputs).lists()


def idle_actions(model: ControllerModel, inputs: HorizonInputs) -> list[Action]:
    """Per step, the action with both loads off in normal mode (whether or not it passes
    the step limits): what the forward pass takes where no action does."""
    unit = model.battery.charge_limit_wh
    normal = min(1.0, model.gamma_max) * unit
    pv = np.asarray(inputs.pv_wh, dtype=float)[:model.n].tolist()
    return [Action(0, 0, False, g, normal, 0.0, 0.0) for g in pv]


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
    offsets: list[float]  # O_k of the module docstring of dp


@dataclass(frozen=True)
class EWindows:
    """Battery grid of one pass: nodes e_lo + step_wh * c, c = 0..cells; stage k holds
    the columns lo[k]..hi[k]."""

    step_wh: float
    cells: int
    lo: np.ndarray
    hi: np.ndarray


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
    passes' copy of ``dpkernels.reachable_rows`` (the same rows)."""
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


def full_windows(model: ControllerModel, step_wh: float, max_cells: int) -> EWindows:
    """Every stage holds the whole range, in at most ``max_cells`` cells."""
    span = model.battery.e_hi_wh - model.battery.e_lo_wh
    cells = max(1, min(math.ceil(span / step_wh - 1e-9), max_cells))
    n1 = model.n + 1
    return EWindows(span / cells, cells, np.zeros(n1, dtype=int), np.full(n1, cells))


def tube_windows(model: ControllerModel, step_wh: float, half_wh: float,
                 e_path: np.ndarray) -> EWindows:
    """Columns within +- half_wh of the battery path (E(0), E(1), ..., E(N))."""
    span = model.battery.e_hi_wh - model.battery.e_lo_wh
    cells = max(1, math.ceil(span / step_wh - 1e-9))
    he = span / cells
    x = (np.asarray(e_path, dtype=float) - model.battery.e_lo_wh) / he
    lo = np.clip(np.floor(x - half_wh / he), 0, cells - 1).astype(int)
    hi = np.clip(np.ceil(x + half_wh / he), lo + 1, cells).astype(int)
    return EWindows(he, cells, lo, hi)


def locate_t(tgl: list[float], t: float, r0: int, r1: int) -> tuple[int, float]:
    """Local cell index and weight of temperature t in rows r0..r1 (clamped)."""
    i = min(max(bisect.bisect_right(tgl, t) - 1, r0), r1 - 1)
    wt = (t - tgl[i]) / (tgl[i + 1] - tgl[i])
    return i - r0, min(max(wt, 0.0), 1.0)


def interp(v: np.ndarray, t_pos: tuple[int, float], x: float) -> float:
    """Bilinear interpolation of a stage array at (t_pos, local E cell position x); a
    position outside the array's columns (beyond rounding) is outside the pass: BIG."""
    last = v.shape[1] - 1
    if x < -EDGE or x > last + EDGE:
        return BIG
    i, wt = t_pos
    j = min(max(math.floor(x), 0), last - 1)
    we = min(max(x - j, 0.0), 1.0)
    row0 = lerp(float(v[i, j]), float(v[i, j + 1]), we)
    row1 = lerp(float(v[i + 1, j]), float(v[i + 1, j + 1]), we)
    return lerp(row0, row1, wt)
