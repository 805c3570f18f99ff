"""The closed loop: observe -> decide -> apply to the plant, one step at a time.

Returns the run as a table with one row per step: the measured state, the controller's
command and its provenance, what the plant actually served and every energy flow.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict

import numpy as np
import pandas as pd

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.base import Controller, Forecast, Observation
from resilient_hems.exogenous import Exogenous
from resilient_hems.sim.faults import FaultInjector
from resilient_hems.sim.plant import plant_params, plant_step

Progress = Callable[[int, int], None]


def run_closed_loop(
    cfg: ScenarioConfig,
    controller: Controller,
    exo: Exogenous,
    progress: Progress | None = None,
) -> pd.DataFrame:
    """Simulate ``exo.n_steps`` steps; ``progress(k, n)`` is called after each step."""
    p = plant_params(cfg)
    t_fr, e_bat = cfg.fridge.initial_temp_c, cfg.battery.initial_energy_wh
    n = exo.n_steps
    faults = FaultInjector(cfg.faults, cfg.simulation.step_s) if cfg.faults.active else None
    rows = []
    for k in range(n):
        obs = Observation(
            k=k, time=exo.times[k], t_fr_c=t_fr, e_bat_wh=e_bat,
            pv_last_wh=exo.pv_wh[k - 1] if k else float("nan"),
        )
        forecast = Forecast(
            pv_wh=exo.pv_wh[k:], t_house_c=exo.t_house_c[k:], secondary_wh=exo.secondary_wh[k:],
            pv_clearsky_wh=exo.pv_clearsky_wh[k:],
        )
        if faults is not None:
            obs, forecast = faults.observe(obs), faults.forecast(forecast)
        decision = controller.decide(obs, forecast)
        cmd = decision.command
        res = plant_step(
            t_fr, e_bat, cmd, exo.pv_wh[k], exo.t_house_c[k], exo.secondary_wh[k], p
        )
        rows.append(
            {
                "t_fr_c": t_fr,
                "e_bat_wh": e_bat,
                "t_house_c": exo.t_house_c[k],
                "measured_t_fr_c": obs.t_fr_c,
                "measured_e_bat_wh": obs.e_bat_wh,
                "estimated_state": decision.extra.get("estimated_state", 0.0),
                "forecast_repaired": decision.extra.get("forecast_repaired", 0.0),
                "pv_potential_wh": exo.pv_wh[k],
                "secondary_demand_wh": exo.secondary_wh[k],
                "cmd_u_fr": cmd.u_fr,
                "cmd_u_s": cmd.u_s,
                "cmd_charge": cmd.charge,
                "cmd_discharge": cmd.discharge,
                "cmd_rate": cmd.rate,
                "source": decision.source,
                "solve_status": decision.status,
                "solve_time_s": decision.solve_time_s,
                "solve_gap": decision.gap,
                "objective": decision.objective,
                **{f"plant_{key}": v for key, v in asdict(res).items()},
            }
        )
        t_fr, e_bat = res.t_fr_c, res.e_bat_wh
        if progress is not None:
            progress(k + 1, n)
    frame = pd.DataFrame(rows, index=exo.times[:n])
    frame.index.name = "time"
    frame["t_fr_next_c"] = frame.pop("plant_t_fr_c")
    frame["e_bat_next_wh"] = frame.pop("plant_e_bat_wh")
    return frame.astype({"source": "string", "solve_status": "string"}).assign(
        secondary_served_wh=lambda f: f["plant_secondary_on"] * f["secondary_demand_wh"],
        fridge_energy_wh=lambda f: f["plant_fridge_on"] * p.fridge.energy_on_wh,
    ).pipe(_check_finite)


def _check_finite(frame: pd.DataFrame) -> pd.DataFrame:
    measured = ["objective", "solve_gap", "measured_t_fr_c", "measured_e_bat_wh"]
    numeric = frame.select_dtypes(include=[np.number]).drop(columns=measured)
    bad = ~np.isfinite(numeric.to_numpy())
    if bad.any():
        col = numeric.columns[np.argwhere(bad)[0][1]]
        raise RuntimeError(f"closed loop produced a non-finite value in column {col}")
    return frame
