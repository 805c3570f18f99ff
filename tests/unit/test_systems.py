"""Systems from parts: the paper's Table II costs and the string scaling, by hand, and what
a sized scenario keeps of the scenario."""

from __future__ import annotations

import pytest

from resilient_hems.config import ConfigError, ScenarioConfig
from resilient_hems.systems import PAPER_SIZES, System


@pytest.mark.parametrize(("name", "panels", "batteries", "cost"), [
    ("A", 3, 2, 1100), ("B", 4, 2, 1200), ("C", 3, 4, 1900), ("D", 4, 4, 2000),
    ("E", 5, 4, 2100), ("F", 6, 4, 2200)])
def test_table_ii_costs_come_out_of_the_price_list(name, panels, batteries, cost):
    s = PAPER_SIZES[name]
    assert (s.panels, s.batteries, s.cost_usd) == (panels, batteries, cost)


def test_size_a_is_the_paper_base_system():
    assert PAPER_SIZES["A"].apply(ScenarioConfig()) == ScenarioConfig()


def test_two_strings_double_every_battery_quantity():
    cfg = System("x", 3, 2).apply(ScenarioConfig())
    b = cfg.battery
    # 2 strings x 2 x 12 V x 225 Ah = 10800 Wh; 20 % floor; 0.15 C = 1620 W; 2 x 844.5 W
    assert (b.capacity_wh, b.min_energy_wh, b.initial_energy_wh) == (10800.0, 2160.0, 10800.0)
    assert b.charge_limit == pytest.approx(1620.0)
    assert b.discharge_limit == pytest.approx(1689.0)
    assert b.voltage_v == 24.0 and cfg.pv.n_panels == 3


def test_a_system_keeps_the_scenarios_reading_of_the_battery_limits():
    per_step = ScenarioConfig().updated(battery={"rate_basis": "energy_per_step_wh"})
    cfg = PAPER_SIZES["E"].apply(per_step)
    assert cfg.battery.rate_basis.value == "energy_per_step_wh"
    assert cfg.battery.charge_wh_per_step(600) == pytest.approx(2 * 810.0)
    assert cfg.pv.n_panels == 5 and cfg.battery.capacity_wh == 10800.0
    assert PAPER_SIZES["E"].apply(ScenarioConfig()).battery.rate_basis.value == "power_w"


def test_a_system_that_is_no_valid_scenario_names_the_size():
    with pytest.raises(ConfigError, match=r"size huge \(500 panels, 1 battery strings\)"):
        System("huge", 500, 1).apply(ScenarioConfig())
