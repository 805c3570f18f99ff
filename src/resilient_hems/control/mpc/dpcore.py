"""What the two dynamic programmes (``dp`` over fridge temperature and battery energy,
``refine`` over battery energy alone) share: the tolerances, the action, an action's exact
battery successor, the column shift an action makes on a stage's window of the E grid, and
interpolation that is exact at the nodes; and how the compiled kernels are had
(``compiled``) and replay a plan. The kernels (``dpkernels``) read the same constants and
step the battery the same way (``tests/unit/test_dp_kernels.py``)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from resilient_hems.control.mpc.problem import ControllerModel, HorizonInputs, simulate_model
from resilient_hems.models.battery import bus_step_wh

if TYPE_CHECKING:
    from resilient_hems.control.mpc.dpaot import Kernels

TOL_E = 1e-9
"""simulate_model's tolerance on e_lo and on the discharge cap [Wh]."""
TOL_T = 1e-9
"""simulate_model's tolerance on t_lo [degC]."""
TOL_G = 1e-12
"""simulate_model's tolerance on gamma_min [-]."""
BIG = 1e30
"""Value of an infeasible state or successor (finite, so the arithmetic stays clean)."""
SNAP_2D = 1e-6
"""``dp``: E shifts this close to a whole number of cells are taken as whole."""
SNAP_1D = 1e-9
"""``refine``: the same for its finer battery grid."""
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


(E_LO, E_HI, ETA_C, ETA_D, UNIT, W_BAT, W_GAM, W_FAST, W_SEC, T_LO, FR_A, FR_B, FR_D, E_ON,
 ETA_INV, G_MIN, G_MAX, DIS_LIM) = range(18)


def model_params(model: ControllerModel) -> np.ndarray:
    """The model's numbers as one float64 vector, indexed by E_LO, E_HI, ... above: what
    the compiled kernels (``dpkernels``) read."""
    b, w, f = model.battery, model.weights, model.fridge
    return np.array([b.e_lo_wh, b.e_hi_wh, b.eta_charge, b.eta_discharge, b.charge_limit_wh,
                     w.battery, w.gamma, w.fast, w.secondary, model.t_lo_c, f.a, f.b_on_c,
                     f.d, f.energy_on_wh, model.eta_inverter, model.gamma_min,
                     model.gamma_max, b.discharge_limit_wh], dtype=np.float64)


def stage_layout(rows: np.ndarray, lo: np.ndarray, hi: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(base, n_rows, n_cols): stage k's values are the n_rows[k] x n_cols[k] row-major
    block at base[k] of one flat buffer."""
    n_rows = (rows[:, 1] - rows[:, 0] + 1).astype(np.int64)
    n_cols = (hi - lo + 1).astype(np.int64)
    base = np.zeros(len(n_rows) + 1, dtype=np.int64)
    base[1:] = np.cumsum(n_rows * n_cols)
    return base, n_rows, n_cols


def compiled() -> Kernels:
    """The compiled kernels, obtained on first use (``dpaot.kernels``: the module built
    ahead of time from ``dpkernels``, else numba's JIT of it). The numpy passes
    (``DPGrid.kernel = "numpy"``) need neither."""
    global _KERNELS
    if _KERNELS is None:
        from resilient_hems.control.mpc.dpaot import kernels

        _KERNELS = kernels()
    return _KERNELS


_KERNELS: Kernels | None = None


def simulate_compiled(model: ControllerModel, inputs: HorizonInputs, u_fr: np.ndarray,
                      u_s: np.ndarray, fast: np.ndarray | None = None,
                      par: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``problem.simulate_model`` by the compiled roll-out (``dpkernels.rollout``): the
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
