"""Build a controller of a scenario by name: ``baseline`` or ``mpc`` (MILP or DP backend)."""

from __future__ import annotations

from functools import partial

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.base import Controller
from resilient_hems.control.baseline import BaselineController
from resilient_hems.control.mpc.controller import MPCController, Solve
from resilient_hems.control.mpc.dp import WarmDP
from resilient_hems.control.mpc.hybrid import solve_hybrid
from resilient_hems.control.mpc.milp import MILPOptions, MILPSolver
from resilient_hems.control.mpc.problem import ControllerModel, controller_model
from resilient_hems.control.supervisor import Supervisor
from resilient_hems.sim.faults import FaultInjector
from resilient_hems.sim.plant import plant_params

CONTROLLERS = ("baseline", "mpc")


def make_controller(cfg: ScenarioConfig, kind: str) -> Controller:
    """A fresh controller behind its supervisor (no state carried over from another run)."""
    if kind not in CONTROLLERS:
        raise ValueError(f"unknown controller {kind!r}; choose one of {', '.join(CONTROLLERS)}")
    model = controller_model(cfg)
    inner = _baseline(cfg) if kind == "baseline" else _mpc(cfg, model)
    return Supervisor(
        inner=inner,
        model=model,
        horizon=cfg.controller.horizon_steps,
        steps_per_day=86400 // cfg.simulation.step_s,
        limits=cfg.supervisor,
    )


def _baseline(cfg: ScenarioConfig) -> BaselineController:
    return BaselineController(
        plant=plant_params(cfg), t_low_c=cfg.fridge.t_low_c, t_high_c=cfg.fridge.t_high_c
    )


def _mpc(cfg: ScenarioConfig, model: ControllerModel) -> MPCController:
    c = cfg.controller
    if c.solver == "dp":
        solve: Solve = WarmDP(model)
    else:
        milp = MILPSolver(
            model, MILPOptions(mip_rel_gap=c.mip_rel_gap, time_limit_s=c.time_limit_s,
                               threads=c.threads)
        )
        solve = milp.solve if c.solver == "milp" else partial(solve_hybrid, model, milp)
    if cfg.faults.solver_failure_rate > 0:
        solve = FaultInjector(cfg.faults, cfg.simulation.step_s).failing(solve)
    return MPCController(
        model=model, solve=solve, fallback=_baseline(cfg),
        fast_factor=cfg.battery.fast_charge_factor,
    )
