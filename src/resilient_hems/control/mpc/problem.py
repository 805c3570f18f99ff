"""The MPC's optimisation problem as data: the controller model, the weights, one
horizon's inputs, a plan, and the objective of a plan (paper eqs. (3)-(12)).

Both solvers (the MILP on HiGHS and the dynamic programme) read these objects, so they
solve the same problem and their plans can be scored by the same function.

Objective, with k = 0..N-1 relative to the current step and states x(k+1) as the
decision states (the measured x(0) is fixed)::

    J = sum_k  zeta_w (N-k) zeta(k+1) - battery_w E(k+1) + gamma_w Gamma(k)
             + fast_w max(Gamma(k) - 1, 0) - secondary_w (N-k) u_s(k)

The paper's weights are (zeta, battery, gamma, secondary) = (1, 1, 1, 10) with no fast
term; ``priority`` weights put the fridge band first, then secondary service, then battery
level, then gentle charging (see ``PRIORITY`` below for the arithmetic).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from resilient_hems.config import ScenarioConfig
from resilient_hems.messages import SolveStatus
from resilient_hems.models.battery import BatteryParams, battery_params, bus_step_wh, lossless
from resilient_hems.models.fridge import FridgeDynamics, fridge_dynamics, next_temperature_c


@dataclass(frozen=True)
class Weights:
    """Objective weights; units per step: zeta [1/degC], battery [1/Wh], secondary [-]."""

    zeta: float
    battery: float
    gamma: float
    fast: float
    secondary: float


PAPER = Weights(zeta=1.0, battery=1.0, gamma=1.0, fast=0.0, secondary=10.0)
"""lambda = (1, 1, 1, 10) exactly as printed (paper section IV-B)."""

PRIORITY = Weights(zeta=100.0, battery=1e-4, gamma=0.0, fast=1e-3, secondary=1.0)
"""Fridge band >> secondary service >> battery level >> gentle charging.

* fridge over secondary: one secondary step (51 Wh) buys about 1.2 compressor steps, i.e.
  about 3 degC-steps of slack; with time weights the worst case trades slack at the
  horizon's end (weight 1) for secondary at its start (weight N = 144), so zeta must exceed
  144/3 ~ 48 x secondary: 100.
* secondary over battery: 51 Wh held for at most 144 steps is worth 51 * 144 * 1e-4 = 0.74
  < 1, the smallest secondary weight.
* battery over gentle charging: a fast-charge unit stores ``E_c`` = 135 Wh for at least a
  step, worth 135 * 1e-4 = 0.0135 > 1e-3.

A longer horizon (``horizon_steps`` N > 144): the first bound is ``zeta > N/3``, so 100 is
too small from N = 300 on (72 h at 10 min: N = 432 needs 144); :func:`controller_model`
scales ``zeta`` by N/144 above 144 steps (:func:`horizon_weights`), which keeps the margin
of 144 steps. The second bound does not depend on N: a step served at k is worth N - k and
its 51 Wh held instead is worth 51 * 1e-4 per step for the N - k steps left, 0.005 (N - k)
(the "144 steps" above is the worst case of that, loosely); the third is per step.
"""

PRIORITY_STEPS = 144
"""The horizon PRIORITY's zeta was set for (see above)."""

WEIGHTS = {"paper": PAPER, "priority": PRIORITY}


def horizon_weights(name: str, n_steps: int) -> Weights:
    """The weights ``name`` for a look-ahead of ``n_steps`` steps: as named, but for
    ``priority`` past :data:`PRIORITY_STEPS`, whose zeta grows with N (``PRIORITY``)."""
    w = WEIGHTS[name]
    if name != "priority" or n_steps <= PRIORITY_STEPS:
        return w
    return replace(w, zeta=w.zeta * n_steps / PRIORITY_STEPS)


@dataclass(frozen=True)
class ControllerModel:
    """The controller's model of the house: constant over a run. Its fridge and battery are
    the same parameter objects as the plant's (``models``), stepped by the same functions.

    ``paper``: eq. (9) with eta_con = 1 and no inverter loss (as printed);
    ``loss_aware``: the plant's eta_c, eta_dc and eta_inv, and its discharge limit.
    ``battery.charge_limit_wh`` is E_c, the energy of Gamma = 1 [Wh].
    """

    n: int
    fridge: FridgeDynamics
    battery: BatteryParams
    eta_inverter: float
    t_lo_c: float
    t_hi_c: float
    gamma_min: float
    gamma_max: float
    weights: Weights

    @property
    def time_weights(self) -> np.ndarray:
        """(N - k) for k = 0..N-1."""
        return np.arange(self.n, 0, -1, dtype=float)


def controller_model(cfg: ScenarioConfig) -> ControllerModel:
    """The controller model a scenario asks for (``controller.controller_model``)."""
    c, step = cfg.controller, cfg.simulation.step_s
    battery = battery_params(cfg.battery, step)
    exact = c.controller_model == "paper"
    if exact:
        battery = lossless(battery, -c.gamma_min * battery.charge_limit_wh)
    return ControllerModel(
        n=c.horizon_steps,
        fridge=fridge_dynamics(cfg.fridge, step),
        battery=battery,
        eta_inverter=1.0 if exact else cfg.inverter.efficiency,
        t_lo_c=cfg.fridge.t_low_c,
        t_hi_c=cfg.fridge.t_high_c,
        gamma_min=c.gamma_min,
        gamma_max=c.gamma_max,
        weights=horizon_weights(c.weights, c.horizon_steps),
    )


@dataclass(frozen=True)
class HorizonInputs:
    """Measured state and forecasts for one solve; arrays have length N."""

    t_fr0_c: float
    e_bat0_wh: float
    pv_wh: np.ndarray  # PV energy potential per step G(k) [Wh]
    t_house_c: np.ndarray
    secondary_wh: np.ndarray  # secondary demand E_s(k) [Wh]; u_s(k) <= 1 only where > 0


@dataclass
class Plan:
    """A solution over the horizon. States are x(k+1), k = 0..N-1."""

    u_fr: np.ndarray
    u_s: np.ndarray
    gamma: np.ndarray
    t_fr_c: np.ndarray
    e_bat_wh: np.ndarray
    objective: float
    status: SolveStatus = SolveStatus.OPTIMAL
    gap: float = 0.0
    solve_time_s: float = 0.0
    info: dict[str, float] = field(default_factory=dict)
    status_detail: str = ""  # the exception of an ERROR, the solver's words for OTHER


def simulate_model(
    model: ControllerModel, inputs: HorizonInputs, u_fr: np.ndarray, u_s: np.ndarray,
    fast: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Roll the controller model forward under on/off decisions.

    Gamma takes the whole PV surplus up to the normal limit (or up to ``gamma_max`` where
    ``fast`` is set) and never past ``e_hi``; a deficit is drawn from the battery.
    Returns (gamma, t_fr, e_bat, feasible) where feasible marks steps that respect the
    hard limits (T >= t_lo, E >= e_lo, Gamma >= gamma_min, discharge cap).
    """
    n = len(u_fr)
    fast = np.zeros(n, dtype=bool) if fast is None else fast
    gamma = np.empty(n)
    t = np.empty(n)
    e = np.empty(n)
    ok = np.empty(n, dtype=bool)
    t_prev, e_prev = inputs.t_fr0_c, inputs.e_bat0_wh
    b, fr = model.battery, model.fridge
    unit = b.charge_limit_wh
    for k in range(n):
        load = (u_fr[k] * fr.energy_on_wh + u_s[k] * inputs.secondary_wh[k])
        net = inputs.pv_wh[k] - load / model.eta_inverter
        cap = (model.gamma_max if fast[k] else min(1.0, model.gamma_max)) * unit
        e_prev, charge = bus_step_wh(e_prev, net, cap, b)
        if net >= 0:
            gamma[k] = charge / unit
            ok[k] = True
        else:
            gamma[k] = net / unit
            ok[k] = (
                e_prev >= b.e_lo_wh - 1e-9
                and gamma[k] >= model.gamma_min - 1e-12
                and -net <= b.discharge_limit_wh + 1e-9
            )
        t_prev = next_temperature_c(t_prev, u_fr[k], inputs.t_house_c[k], fr)
        ok[k] &= t_prev >= model.t_lo_c - 1e-9
        t[k], e[k] = t_prev, e_prev
    return gamma, t, e, ok


def objective(
    model: ControllerModel, u_s: np.ndarray, gamma: np.ndarray, t_fr: np.ndarray,
    e_bat: np.ndarray,
) -> float:
    """The objective J of a plan (see the module docstring)."""
    w, tw = model.weights, model.time_weights
    zeta = np.maximum(t_fr - model.t_hi_c, 0.0)
    return float(
        w.zeta * tw @ zeta
        - w.battery * e_bat.sum()
        + w.gamma * gamma.sum()
        + w.fast * np.maximum(gamma - 1.0, 0.0).sum()
        - w.secondary * tw @ u_s
    )
