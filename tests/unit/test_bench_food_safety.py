"""The bench judges its runs' food safety by the scenario's ``[food_safety]``, as every
other study does, not by the module's defaults."""

from __future__ import annotations

import pytest

import resilient_hems.studies.bench.cases as cases
from resilient_hems.config import ScenarioConfig
from resilient_hems.control.factory import resolve
from resilient_hems.food_safety import FoodSafetyRules
from resilient_hems.studies.bench.cases import CaseSpec, case_summary, run_case


@pytest.mark.parametrize("max_h", [0.5, 6.0])
def test_bench_metrics_use_the_scenarios_food_safety_rules(monkeypatch, max_h):
    cfg = ScenarioConfig().updated(simulation={"days": 0.25},
                                   food_safety={"usda_max_h": max_h, "cdc_max_no_power_h": 1.0})
    spec = CaseSpec(name="baseline-6h", run=resolve(cfg, "baseline"))
    seen: list[FoodSafetyRules] = []
    real = cases.run_metrics

    def spy(*args, **kwargs):
        seen.append(kwargs.get("food"))
        return real(*args, **kwargs)

    monkeypatch.setattr(cases, "run_metrics", spy)
    summary = case_summary(spec, run_case(spec))
    assert seen == [FoodSafetyRules(usda_temp_c=cfg.food_safety.usda_temp_c, usda_max_h=max_h,
                                    cdc_max_no_power_h=1.0)]
    assert summary["steps"] == 36
