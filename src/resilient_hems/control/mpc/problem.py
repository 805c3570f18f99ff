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

A coarse tail (``[controller] tail_from_step``, ``tail_stage_steps``; :class:`Tail`): from
stage ``start`` on, each stage spans ``m`` simulation steps under one decision, with the
fridge and battery stepped over the whole stage (``fridge_dynamics`` and ``battery_params``
of m steps) on the stage's summed PV and secondary demand and its house temperature
weighted as the fridge's exact response weighs it. The objective stays the fine one's,
each stage standing for its steps: with L the look-ahead in steps and stage k spanning
steps j..j+m-1, its time weight is ``sum_i (L - i)`` over those steps (L - k for a fine
stage, as without a tail), and its battery, gamma and fast terms count m times::

    J = sum_k  zeta_w w(k) zeta(k+1) - battery_w m(k) E(k+1) + m(k) (gamma_w Gamma(k)
             + fast_w max(Gamma(k) - 1, 0)) - secondary_w w(k) u_s(k)

with Gamma(k) the charge over the stage's own E_c (m times a step's). A tail stage's
compressor runs for l of its m steps (``u_fr`` = l/m: l/m of the stage's b_on and E_on, as
if its runs were spread over the stage), its secondary loads for all or none. Stages of one
step (m = 1 throughout) are the plain horizon exactly.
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
class Tail:
    """The horizon's coarse tail: stages ``start`` .. N-1 each span ``steps`` simulation
    steps under one decision, with ``fridge`` and ``battery`` over such a stage (see the
    module docstring)."""

    start: int
    steps: int
    fridge: FridgeDynamics
    battery: BatteryParams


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
    tail: Tail | None = None  # None: every stage is one step

    @property
    def time_weights(self) -> np.ndarray:
        """(N - k) for k = 0..N-1; with a tail, each stage's sum of its steps' (L - j)."""
        if self.tail is None:
            return np.arange(self.n, 0, -1, dtype=float)
        m = self.stage_steps
        ends = np.cumsum(m)  # steps before each stage's end
        total = float(ends[-1])
        first = total - (ends - m)  # L - j of the stage's first step
        return m * first - m * (m - 1) / 2.0

    @property
    def stage_steps(self) -> np.ndarray:
        """Simulation steps of each stage: 1, or the tail's ``steps`` from its start."""
        m = np.ones(self.n)
        if self.tail is not None:
            m[self.tail.start:] = self.tail.steps
        return m

    @property
    def lookahead_steps(self) -> int:
        """The simulation steps the horizon covers (N without a tail): the forecast's
        length."""
        t = self.tail
        return self.n if t is None else t.start + (self.n - t.start) * t.steps

    def segments(self) -> list[tuple[int, int, ControllerModel]]:
        """(first stage, end stage, a model without a tail of those stages' dynamics): the
        whole horizon, or its fine part and its tail."""
        t = self.tail
        if t is None:
            return [(0, self.n, self)]
        fine = replace(self, n=t.start, tail=None)
        coarse = replace(self, n=self.n - t.start, fridge=t.fridge, battery=t.battery,
                         tail=None)
        return [(0, t.start, fine), (t.start, self.n, coarse)]


def controller_model(cfg: ScenarioConfig) -> ControllerModel:
    """The controller model a scenario asks for (``controller.controller_model``)."""
    c, step = cfg.controller, cfg.simulation.step_s
    battery = battery_params(cfg.battery, step)
    exact = c.controller_model == "paper"
    if exact:
        battery = lossless(battery, -c.gamma_min * battery.charge_limit_wh)
    tail, n = None, c.horizon_steps
    if c.tail_from_step > 0:
        m = c.tail_stage_steps
        coarse = battery_params(cfg.battery, step * m)
        if exact:
            coarse = lossless(coarse, -c.gamma_min * coarse.charge_limit_wh)
        tail = Tail(c.tail_from_step, m, fridge_dynamics(cfg.fridge, step * m), coarse)
        n = c.tail_from_step + (c.horizon_steps - c.tail_from_step) // m
    return ControllerModel(
        n=n,
        fridge=fridge_dynamics(cfg.fridge, step),
        battery=battery,
        eta_inverter=1.0 if exact else cfg.inverter.efficiency,
        t_lo_c=cfg.fridge.t_low_c,
        t_hi_c=cfg.fridge.t_high_c,
        gamma_min=c.gamma_min,
        gamma_max=c.gamma_max,
        weights=horizon_weights(c.weights, c.horizon_steps),
        tail=tail,
    )


@dataclass(frozen=True)
class HorizonInputs:
    """Measured state and forecasts for one solve; arrays have length N."""

    t_fr0_c: float
    e_bat0_wh: float
    pv_wh: np.ndarray  # PV energy potential per step G(k) [Wh]
    t_house_c: np.ndarray
    secondary_wh: np.ndarray  # secondary demand E_s(k) [Wh]; u_s(k) <= 1 only where > 0


def stage_inputs(model: ControllerModel, inputs: HorizonInputs) -> HorizonInputs:
    """A horizon of steps (at least ``model.lookahead_steps`` long) as the model's stages:
    ``inputs`` itself without a tail; else its fine steps, then per tail stage the summed PV
    and secondary demand and the house temperature weighted as the fridge's response over
    the stage weighs it (a^(m-1-i) for its step i: exact for the fridge under one decision)."""
    t = model.tail
    if t is None:
        return inputs
    need, m, n_tail = model.lookahead_steps, t.steps, model.n - t.start
    for name in ("pv_wh", "t_house_c", "secondary_wh"):
        if len(getattr(inputs, name)) < need:
            raise ValueError(f"inputs.{name} has fewer than the horizon's {need} steps")

    def staged(x: np.ndarray, how: str) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        blocks = x[t.start:need].reshape(n_tail, m)
        if how == "sum":
            tail = blocks.sum(axis=1)
        else:
            w = model.fridge.a ** np.arange(m - 1, -1, -1, dtype=float)
            tail = blocks @ (w / w.sum())
        return np.concatenate((x[:t.start], tail))

    return replace(inputs, pv_wh=staged(inputs.pv_wh, "sum"),
                   t_house_c=staged(inputs.t_house_c, "mean"),
                   secondary_wh=staged(inputs.secondary_wh, "sum"))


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
    hard limits (T >= t_lo, E >= e_lo, Gamma >= gamma_min, discharge cap). With a tail,
    ``inputs`` are the model's stages (:func:`stage_inputs`), each stepped by its own
    dynamics.
    """
    if model.tail is not None:
        return _simulate_segments(model, inputs, u_fr, u_s, fast, simulate_model)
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


def _simulate_segments(model: ControllerModel, inputs: HorizonInputs, u_fr: np.ndarray,
                       u_s: np.ndarray, fast: np.ndarray | None, simulate
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``simulate`` (``simulate_model`` or its compiled copy) over each segment of a model
    with a tail (``ControllerModel.segments``), from where the last one ended."""
    n = len(u_fr)
    fast = np.zeros(n, dtype=bool) if fast is None else np.asarray(fast)
    t0, e0, parts = inputs.t_fr0_c, inputs.e_bat0_wh, []
    for k0, k1, seg in model.segments():
        k1 = min(k1, n)
        if k1 <= k0:
            break
        sub = replace(inputs, t_fr0_c=t0, e_bat0_wh=e0,
                      pv_wh=np.asarray(inputs.pv_wh)[k0:k1],
                      t_house_c=np.asarray(inputs.t_house_c)[k0:k1],
                      secondary_wh=np.asarray(inputs.secondary_wh)[k0:k1])
        part = simulate(replace(seg, n=k1 - k0), sub, np.asarray(u_fr)[k0:k1],
                        np.asarray(u_s)[k0:k1], fast[k0:k1])
        parts.append(part)
        t0, e0 = float(part[1][-1]), float(part[2][-1])
    gamma, t, e, ok = (np.concatenate([p[i] for p in parts]) for i in range(4))
    return gamma, t, e, ok


def objective(
    model: ControllerModel, u_s: np.ndarray, gamma: np.ndarray, t_fr: np.ndarray,
    e_bat: np.ndarray,
) -> float:
    """The objective J of a plan (see the module docstring)."""
    if model.tail is not None:
        return _tail_objective(model, u_s, gamma, t_fr, e_bat)
    w, tw = model.weights, model.time_weights
    zeta = np.maximum(t_fr - model.t_hi_c, 0.0)
    return float(
        w.zeta * tw @ zeta
        - w.battery * e_bat.sum()
        + w.gamma * gamma.sum()
        + w.fast * np.maximum(gamma - 1.0, 0.0).sum()
        - w.secondary * tw @ u_s
    )


def _tail_objective(model: ControllerModel, u_s: np.ndarray, gamma: np.ndarray,
                    t_fr: np.ndarray, e_bat: np.ndarray) -> float:
    """J of a model with a tail (the module docstring): stages count as their steps."""
    w, tw, m = model.weights, model.time_weights, model.stage_steps
    zeta = np.maximum(t_fr - model.t_hi_c, 0.0)
    return float(
        w.zeta * tw @ zeta
        - w.battery * (m * e_bat).sum()
        + w.gamma * (m * gamma).sum()
        + w.fast * (m * np.maximum(gamma - 1.0, 0.0)).sum()
        - w.secondary * tw @ u_s
    )
