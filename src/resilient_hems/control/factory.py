"""The registry of controller variants and ``make_controller``, the only way to build one.

A variant is a controller kind (``baseline`` or ``mpc``) with overrides of the scenario's
``[controller]`` section, so every named run of the project (the paper's formulation, the
lossless model, the hybrid solver) is one entry here, used alike by ``hems simulate``,
``hems reproduce``, ``hems bench`` and the sweeps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from types import MappingProxyType
from typing import Any, Literal

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.baseline import BaselineController
from resilient_hems.control.mpc.controller import MPCController, Solve
from resilient_hems.control.mpc.dp import DPGrid, WarmDP, solve_dp
from resilient_hems.control.mpc.faulty import failing
from resilient_hems.control.mpc.problem import ControllerModel, controller_model
from resilient_hems.control.robust import PVErrorDerating
from resilient_hems.control.supervisor import Supervisor


@dataclass(frozen=True)
class Variant:
    """A named controller: its kind and its ``[controller]`` overrides."""

    name: str
    kind: Literal["baseline", "mpc"]
    overrides: dict[str, Any] = field(default_factory=dict)
    description: str = ""


VARIANTS = MappingProxyType({v.name: v for v in (
    Variant("baseline", "baseline", {}, "the paper's rule-based controller (section III-C)"),
    Variant("baseline_no_charge_when_shed", "baseline", {"baseline_charges_when_shed": False},
            "the baseline without PV charging while every load is shed (interpretation 12)"),
    Variant("mpc", "mpc", {}, "the default MPC: priority weights, losses in the model, DP"),
    Variant("mpc_lossless", "mpc", {"controller_model": "paper"},
            "priority weights, the paper's lossless controller model"),
    Variant("mpc_paper", "mpc", {"weights": "paper", "controller_model": "paper"},
            "the paper's formulation exactly: its weights and its lossless model"),
    Variant("mpc_robust", "mpc", {"robust": "pv_quantile"},
            "the default MPC planning on the PV forecast lowered by its recent errors"),
    Variant("mpc_hybrid", "mpc", {"solver": "hybrid"},
            "the default MPC with the DP's plan as HiGHS's MIP start"),
    Variant("mpc_numpy", "mpc", {"solver": "dp_numpy"},
            "the default MPC on the DP's numpy passes (the solver before the compiled kernels)"),
)})
"""Every named controller, by name."""

REPRODUCTION = ("baseline", "mpc", "mpc_lossless", "mpc_paper")
"""The variants of ``hems reproduce``."""

SolveFactory = Callable[[ControllerModel], Solve]
"""Builds an MPC's solve from its model (the bench's alternative grids and references)."""


def variant(kind: str) -> Variant:
    """The variant called ``kind``; a ValueError naming the known ones otherwise."""
    if kind not in VARIANTS:
        raise ValueError(f"unknown controller {kind!r}; choose one of {', '.join(VARIANTS)}")
    return VARIANTS[kind]


@dataclass(frozen=True)
class VariantRun:
    """A scenario as one controller variant runs it: the variant, and the scenario with the
    variant's ``[controller]`` overrides applied. :func:`resolve` makes one, the only place
    the overrides are applied (a scenario's whole resolution, of which this is one layer, is
    ``studies.scenario.resolve_scenario``'s); what builds a controller takes it as it is."""

    variant: Variant
    config: ScenarioConfig

    @property
    def name(self) -> str:
        return self.variant.name


def resolve(cfg: ScenarioConfig, kind: str) -> VariantRun:
    """``cfg`` as variant ``kind`` runs it; a ValueError naming the known ones for a name
    that is not registered."""
    v = variant(kind)
    return VariantRun(v, cfg.updated(controller=v.overrides) if v.overrides else cfg)


def make_controller(run: VariantRun, solve: SolveFactory | None = None) -> Supervisor:
    """A fresh controller of the run's variant behind its supervisor (no state carried over
    from another run). ``solve`` replaces the MPC's solver; solver faults of
    ``run.config.faults`` wrap whichever solve it gets."""
    cfg = run.config
    model = controller_model(cfg)
    always_on = always_on_wh(cfg)
    inner = (BaselineController(model, charges_when_shed=cfg.controller.baseline_charges_when_shed,
                                always_on_wh=always_on)
             if run.variant.kind == "baseline" else _mpc(cfg, model, solve))
    c, steps_per_day = cfg.controller, 86400 // cfg.simulation.step_s
    robust = None if c.robust == "none" else PVErrorDerating(
        c.horizon_steps, c.robust_memory_days * steps_per_day, c.robust_z)
    return Supervisor(
        inner=inner,
        model=model,
        horizon=c.horizon_steps,
        steps_per_day=steps_per_day,
        limits=cfg.supervisor,
        robust=robust,
        always_on_wh=always_on,
    )


def always_on_wh(cfg: ScenarioConfig) -> float:
    """The always-on load's energy a step (``[loads] always_on_w``) that every controller
    reserves [Wh]."""
    return cfg.loads.always_on_w * cfg.simulation.step_s / 3600.0


def cold_solve(run: VariantRun) -> Solve:
    """The solver of an MPC variant's run without the closed loop's warm start, for
    horizons that do not follow each other (the bench's samples)."""
    if run.variant.kind != "mpc":
        raise ValueError(f"controller {run.name!r} has no solver")
    return _default_solve(run.config, controller_model(run.config), warm=False)


def _default_solve(cfg: ScenarioConfig, model: ControllerModel, warm: bool = True) -> Solve:
    c = cfg.controller
    if c.solver in ("dp", "dp_numpy"):
        grid = (DPGrid(kernel="numpy") if c.solver == "dp_numpy" else DPGrid()).finer(
            c.dp_grid_scale)
        return WarmDP(model, grid) if warm else partial(solve_dp, model, grid=grid)
    # HiGHS only when a variant asks for it: the CLI imports this registry for its help
    from resilient_hems.control.mpc.hybrid import solve_hybrid
    from resilient_hems.control.mpc.milp import MILPOptions, MILPSolver

    milp = MILPSolver(
        model, MILPOptions(mip_rel_gap=c.mip_rel_gap, time_limit_s=c.time_limit_s,
                           threads=c.threads)
    )
    return milp.solve if c.solver == "milp" else partial(solve_hybrid, model, milp)


def _mpc(cfg: ScenarioConfig, model: ControllerModel, solve: SolveFactory | None
         ) -> MPCController:
    chosen = _default_solve(cfg, model) if solve is None else solve(model)
    if cfg.faults.solver_failure_rate > 0:
        chosen = failing(chosen, cfg.faults)
    always_on = always_on_wh(cfg)
    return MPCController(model=model, solve=chosen,
                         fallback=BaselineController(model, always_on_wh=always_on),
                         fast_factor=cfg.battery.fast_charge_factor,
                         solve_deadline_s=cfg.controller.solve_deadline_s,
                         always_on_wh=always_on)
