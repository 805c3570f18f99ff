"""What every part of the dynamic programme shares, at the bottom of the package (``kernels``,
``passes`` and ``solver`` read it; it reads none of them): the settings (``DPGrid``, and
``RefineGrid`` for the refinement), the tolerances, the actions of every stage
(``ActionTable``), an action's exact battery successor, the column shift an action makes on
a stage's window of the E grid, the temperature nodes, the battery windows of a pass
(``EWindows``: the whole range, or a tube around a battery path), interpolation that is
exact at the nodes, and the model's numbers as the compiled kernels read them. The kernels
read the same constants and step the battery the same way
(``tests/unit/test_dp_kernels.py``). See ``solver`` for the method.

Only windows are ever stored: a pass holds, per stage, the columns lo[k]..hi[k] of the
global E grid ``e_lo + step_wh * c``, never an array over the whole battery range, so a
tube pass costs the same for any battery size; the full-range (guide) pass has at most
``max_e_cells`` columns, its spacing widened for a larger battery (``full_e_step_wh`` in a
plan's info says which spacing it used)."""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

from resilient_hems.control.mpc.problem import ControllerModel, HorizonInputs
from resilient_hems.models.battery import bus_step_wh

TOL_E = 1e-9
"""simulate_model's tolerance on e_lo and on the discharge cap [Wh]."""
TOL_T = 1e-9
"""simulate_model's tolerance on t_lo [degC]."""
TOL_G = 1e-12
"""simulate_model's tolerance on gamma_min [-]."""
BIG = 1e30
"""Value of an infeasible state or successor (finite, so the arithmetic stays clean)."""
SNAP_2D = 1e-6
"""The two-dimensional DP: E shifts this close to a whole number of cells are taken as whole."""
SNAP_1D = 1e-9
"""The refinement: the same for its finer battery grid."""
EDGE = 1e-6
"""A successor this far (in cells) outside a window's columns is rounding, not outside."""
CLIP_EPS = 1e-12
"""Cells whose clipped-charge boundary is within this of a node count as clipped."""


class Action(NamedTuple):
    """One decision of a step that passes its limits on Gamma.

    ``net`` is PV minus load at the battery bus [Wh], ``cap`` the charge cap of the mode
    [Wh], ``delta`` the battery change [Wh] before clipping at e_hi, ``cost`` the gamma,
    fast and secondary terms when not clipped."""

    u_fr: int
    u_s: int
    fast: bool
    net: float
    cap: float
    delta: float
    cost: float


@dataclass(frozen=True)
class ActionTable:
    """Every stage's actions as flat arrays (what the compiled kernels read): stage k's are
    rows start[k]..start[k+1]-1, in the order of :meth:`stage`."""

    start: np.ndarray  # (N + 1,) int64
    u_fr: np.ndarray  # int64
    u_s: np.ndarray  # int64
    fast: np.ndarray  # bool
    net: np.ndarray  # float64, as Action
    cap: np.ndarray
    delta: np.ndarray
    cost: np.ndarray

    def stage(self, k: int) -> list[Action]:
        """Stage k's actions as :class:`Action` tuples."""
        i, j = int(self.start[k]), int(self.start[k + 1])
        cols = (self.u_fr[i:j].tolist(), self.u_s[i:j].tolist(), self.fast[i:j].tolist(),
                self.net[i:j].tolist(), self.cap[i:j].tolist(), self.delta[i:j].tolist(),
                self.cost[i:j].tolist())
        return [Action(*a) for a in zip(*cols, strict=True)]

    def lists(self) -> list[list[Action]]:
        """Every stage's actions (what the numpy passes read)."""
        return [self.stage(k) for k in range(len(self.start) - 1)]

    def has_u(self) -> np.ndarray:
        """(N, 2): whether stage k has an action with u_fr = 0, 1."""
        n = len(self.start) - 1
        stage = np.repeat(np.arange(n), np.diff(self.start))
        out = np.zeros((n, 2), dtype=np.bool_)
        out[stage, self.u_fr] = True
        return out


def successor(model: ControllerModel, a: Action, e_wh: float, k: int
              ) -> tuple[float, float, float]:
    """(E', cost, shortfall) of action ``a`` at step k from battery energy ``e_wh``, as
    ``simulate_model`` steps it: a charge clipped at e_hi has its Gamma terms recomputed;
    shortfall is how far a discharge lands below e_lo (beyond the tolerance) [Wh]."""
    w, b = model.weights, model.battery
    net, cap, cost = a.net, a.cap, a.cost
    e_next, charge = bus_step_wh(e_wh, net, cap, b)
    if net >= 0:
        if charge < min(net, cap):
            gamma = charge / b.charge_limit_wh
            cost = (w.gamma * gamma + w.fast * max(gamma - 1.0, 0.0)
                    - w.secondary * (model.n - k) * a.u_s)
        return e_next, cost, 0.0
    return e_next, cost, max(b.e_lo_wh - TOL_E - e_next, 0.0)


@dataclass(frozen=True)
class Shift:
    """An action's E successor on the next stage's window: local column ``l + whole +
    frac`` for column l of this stage's window; columns ``first..stop-1`` land inside it
    (unclipped), ``cells`` is the shift in grid cells."""

    cells: float
    whole: int
    frac: float
    first: int
    stop: int


def shift(delta_wh: float, step_wh: float, offset: int, width: int, width_next: int,
          snap: float) -> Shift:
    """The shift of a battery change ``delta_wh`` between a stage's window (``width``
    columns) and the next one (``width_next`` columns, starting ``offset`` columns before
    this one's start); shifts within ``snap`` of a whole number of cells are taken as whole."""
    s = delta_wh / step_wh
    if abs(s - round(s)) < snap:
        s = float(round(s))
    m = math.floor(s)
    f = s - m
    whole = m + offset
    return Shift(s, whole, f, max(0, -whole),
                 min(width, width_next - whole - (1 if f > 0.0 else 0)))


def lerp(a: float, b: float, f: float) -> float:
    """a + f (b - a), exact at f = 1: with a = 1e30 (infeasible) the difference would
    cancel to 0."""
    return b if f == 1.0 else a + f * (b - a)


PAR_NAMES = ("E_LO", "E_HI", "ETA_C", "ETA_D", "UNIT", "W_BAT", "W_GAM", "W_FAST", "W_SEC",
             "T_LO", "FR_A", "FR_B", "FR_D", "E_ON", "ETA_INV", "G_MIN", "G_MAX", "DIS_LIM")
(E_LO, E_HI, ETA_C, ETA_D, UNIT, W_BAT, W_GAM, W_FAST, W_SEC, T_LO, FR_A, FR_B, FR_D, E_ON,
 ETA_INV, G_MIN, G_MAX, DIS_LIM) = range(len(PAR_NAMES))


def model_params(model: ControllerModel) -> np.ndarray:
    """The model's numbers as one float64 vector, indexed by E_LO, E_HI, ... above: what
    the compiled kernels (``kernels``) read."""
    b, w, f = model.battery, model.weights, model.fridge
    return np.array([b.e_lo_wh, b.e_hi_wh, b.eta_charge, b.eta_discharge, b.charge_limit_wh,
                     w.battery, w.gamma, w.fast, w.secondary, model.t_lo_c, f.a, f.b_on_c,
                     f.d, f.energy_on_wh, model.eta_inverter, model.gamma_min,
                     model.gamma_max, b.discharge_limit_wh], dtype=np.float64)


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


Kernel = Literal["numba", "numpy"]
"""How a pass runs: compiled loops (``kernels``, the default) or numpy slicing (both in
``passes``); both compute the same numbers in the same order."""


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
    with the offsets described in ``solver``, resolves the objective to ~1e-4 near good
    states. ``refine`` re-solves the secondary schedule and charge modes of the plan on a
    fine battery grid with its compressor schedule fixed (``solver``, "Refinement"); None
    skips it.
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

    def finer(self, scale: int) -> DPGrid:
        """This grid ``scale`` times finer, for a convergence study (``[controller]
        dp_grid_scale``): every spacing divided by ``scale`` (the fine pass's temperature,
        above-band temperature and battery spacings, the guide pass's two, the
        refinement's battery spacing) and the full-range pass's cell budget multiplied by
        it (so the guide's spacing really shrinks); every width kept in degC and Wh (the
        fine temperature band's margin, the tube's +- ``tube_half_width_wh``, the
        refinement's +- ``half_width_wh``), so a finer solve searches the same region at
        ``scale`` times the resolution (about ``scale**2`` the cells of a 2-D pass,
        ``scale`` those of the refinement). ``scale`` 1 returns this grid itself."""
        if isinstance(scale, bool) or not isinstance(scale, int) or scale < 1:
            raise ValueError(f"DPGrid.finer: scale must be an int >= 1, got {scale!r}")
        if scale == 1:
            return self
        s = float(scale)
        guide = None if self.guide is None else (self.guide[0] / s, self.guide[1] / s)
        refine = None if self.refine is None else RefineGrid(
            e_step_wh=self.refine.e_step_wh / s, half_width_wh=self.refine.half_width_wh)
        # every other field (widths, dtype, kernel) as it is
        return dataclasses.replace(self, t_step_c=self.t_step_c / s,
                                   e_step_wh=self.e_step_wh / s,
                                   t_coarse_step_c=self.t_coarse_step_c / s, guide=guide,
                                   max_e_cells=self.max_e_cells * scale, refine=refine)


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


@dataclass(frozen=True)
class EWindows:
    """Battery grid of one pass: nodes e_lo + step_wh * c, c = 0..cells; stage k holds
    the columns lo[k]..hi[k]."""

    step_wh: float
    cells: int
    lo: np.ndarray
    hi: np.ndarray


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


def interp_1d(v: np.ndarray, x: float) -> float:
    """Linear interpolation of a stage vector at local E cell position x (the refinement's
    ``interp``): BIG outside its cells, or where it has fewer than two."""
    last = len(v) - 1
    if x < -EDGE or x > last + EDGE or last < 1:
        return BIG
    j = min(max(math.floor(x), 0), last - 1)
    f = min(max(x - j, 0.0), 1.0)
    return lerp(float(v[j]), float(v[j + 1]), f)
