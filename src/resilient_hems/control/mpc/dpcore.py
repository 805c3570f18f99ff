"""What the two dynamic programmes (``dp`` over fridge temperature and battery energy,
``refine`` over battery energy alone) share: the action tuple, an action's exact battery
successor, the column shift an action makes on a stage's window of the E grid, and
interpolation that is exact at the nodes."""

from __future__ import annotations

import math
from dataclasses import dataclass

from resilient_hems.control.mpc.problem import ControllerModel
from resilient_hems.models.battery import bus_step_wh

TOL_E = 1e-9  # simulate_model's tolerance on e_lo

Action = tuple[int, int, bool, float, float, float, float]
"""(u_fr, u_s, fast, net, cap, delta, cost): net is PV minus load at the battery bus [Wh],
cap the charge cap of the mode [Wh], delta the battery change [Wh] before clipping at e_hi,
cost the gamma, fast and secondary terms when not clipped."""


def successor(model: ControllerModel, a: Action, e_wh: float, k: int
              ) -> tuple[float, float, float]:
    """(E', cost, shortfall) of action ``a`` at step k from battery energy ``e_wh``, as
    ``simulate_model`` steps it: a charge clipped at e_hi has its Gamma terms recomputed;
    shortfall is how far a discharge lands below e_lo (beyond the tolerance) [Wh]."""
    w, b = model.weights, model.battery
    net, cap, cost = a[3], a[4], a[6]
    e_next, charge = bus_step_wh(e_wh, net, cap, b)
    if net >= 0:
        if charge < min(net, cap):
            gamma = charge / b.charge_limit_wh
            cost = (w.gamma * gamma + w.fast * max(gamma - 1.0, 0.0)
                    - w.secondary * (model.n - k) * a[1])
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
