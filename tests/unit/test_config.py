"""Configuration: defaults are the paper's, TOML round-trips, bad fields are named."""

import tomllib

import pytest

from resilient_hems.config import ConfigError, ScenarioConfig, load_config, parse_config, to_toml


def test_defaults_are_the_papers_values():
    c = ScenarioConfig()
    assert (c.pv.n_panels, c.pv.rated_power_w, c.pv.gamma_pct_per_c) == (3, 285.0, -0.39)
    assert (c.pv.u0_w_m2k, c.pv.u1_w_m3sk) == (25.0, 6.84)
    assert (c.battery.min_energy_wh, c.battery.capacity_wh) == (1080.0, 5400.0)
    assert (c.battery.charge_limit, c.battery.discharge_limit) == (810.0, 844.5)
    assert (c.fridge.capacitance_j_per_c, c.fridge.resistance_c_per_w) == (8937.4, 1.4749)
    assert c.fridge.cop == 0.2324 and c.inverter.efficiency == 0.9
    assert c.controller.horizon_steps == 144 and c.simulation.n_steps == 1008
    assert c.fridge.initial_temp_c == 2.0 and c.battery.initial_energy_wh == 5400.0


def test_toml_round_trip(tmp_path):
    text = to_toml(ScenarioConfig())
    tomllib.loads(text)
    path = tmp_path / "s.toml"
    path.write_text(text)
    assert load_config(path) == ScenarioConfig()


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"battery": {"capacity_wh": -5}}, "battery.capacity_wh = -5"),
        ({"battery": {"min_energy_wh": 6000}}, "must be below capacity_wh"),
        ({"fridge": {"t_low_c": 5}}, "t_low_c (5.0) must be below t_high_c"),
        ({"battery": {"eta_charge": 1.2}}, "less than or equal to 1"),
        ({"battery": {"eta_charge": 0}}, "greater than 0"),
        ({"pv": {"n_panel": 3}}, "pv.n_panel"),
        ({"pv": {"n_panels": "three"}}, "pv.n_panels = 'three'"),
        ({"simulation": {"step_s": 700}}, "must divide a day"),
        ({"loads": {"secondary": [{"name": "x", "count": 1, "power_w": 5, "start_hour": 3,
                                    "end_hour": 3}]}}, "schedule is empty"),
    ],
)
def test_bad_fields_are_named(data, needle):
    with pytest.raises(ConfigError) as err:
        parse_config(data, "test.toml")
    assert needle in str(err.value)
    assert "test.toml" in str(err.value)


def test_unreadable_or_invalid_toml(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[pv\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
