"""The horizons a ``hems bench`` run sampled, rebuilt from its JSON: each sample's step and
measured state, the bundled Irma week as a perfect forecast (what the bench itself solved)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.mpc.problem import ControllerModel, HorizonInputs, controller_model
from resilient_hems.exogenous import build_exogenous
from resilient_hems.studies.scenario import resolve_scenario


def sampled_horizons(bench_json: Path, case: str
                     ) -> tuple[dict[str, Any], ControllerModel, list[dict[str, Any]],
                                list[HorizonInputs]]:
    """(bench result, controller model, samples with a best J, their horizons)."""
    result = json.loads(bench_json.read_text())
    comp = next((c for c in result["comparisons"] if c["case"] == case), None)
    if comp is None:
        raise SystemExit(f"{bench_json} has no comparison for case {case!r}")
    days = float(result["scenario"]["days"])
    cfg = resolve_scenario(ScenarioConfig(), case,
                           options=[("the bench's days", {"simulation": {"days": days}})]).config
    exo = build_exogenous(cfg)
    model = controller_model(cfg)
    n = model.n
    samples = [s for s in comp["samples"] if s["best_objective"] is not None]
    horizons = [HorizonInputs(s["t_fr0_c"], s["e_bat0_wh"], exo.pv_wh[s["step"]:s["step"] + n],
                              exo.t_house_c[s["step"]:s["step"] + n],
                              exo.secondary_wh[s["step"]:s["step"] + n]) for s in samples]
    return result, model, samples, horizons
