"""Configuration: defaults are the paper's, TOML round-trips, bad fields are named."""

import tomllib
from pathlib import Path

import pytest

from resilient_hems.config import ConfigError, ScenarioConfig, load_config, parse_config, to_toml
from resilient_hems.control.mpc.problem import controller_model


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
        ({"fridge": {"t_low_c": 5}}, "fridge.t_low_c = 5.0: must be below t_high_c (4.0)"),
        ({"battery": {"eta_charge": 1.2}}, "less than or equal to 1"),
        ({"battery": {"eta_charge": 0}}, "greater than or equal to 0.5"),
        ({"pv": {"n_panel": 3}}, "pv.n_panel = 3: not a known field"),
        ({"pv": {"n_panels": "three"}}, 'pv.n_panels = "three"'),
        ({"simulation": {"step_s": 700}}, "simulation.step_s = 700: must divide a day"),
        # 0.7 days are 144 whole steps of 420 s, but a day is not (205.7): the nearest
        # divisors of 86400 are named
        ({"simulation": {"step_s": 420, "days": 0.7}},
         "simulation.step_s = 420: must divide a day (86400 s), e.g. 400 or 432"),
        ({"loads": {"secondary": [{"name": "x", "count": 1, "power_w": 5, "start_hour": 3,
                                    "end_hour": 3}]}},
         "loads.secondary.0.end_hour = 3.0: equals start_hour (3.0) of load 'x'; the schedule "
         "is empty"),
        ({"battery": {"initial_energy_wh": 6000}},
         "battery.initial_energy_wh = 6000.0: must lie between min_energy_wh (1080.0) and "
         "capacity_wh (5400.0)"),
        ({"simulation": {"start": "2017-09-11T00:00:00"}},
         'simulation.start = "2017-09-11T00:00:00": needs a UTC offset'),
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


def test_messages_read_field_value_rule():
    """No message carries pydantic's "Value error, " or a stray "= [" from a dict input."""
    cases = [{"battery": {"initial_energy_wh": 6000}}, {"battery": {"min_energy_wh": 6000}},
             {"fridge": {"t_low_c": 5}}, {"simulation": {"days": 0.001}}]
    for data in cases:
        with pytest.raises(ConfigError) as err:
            parse_config(data, "test.toml")
        line = str(err.value).splitlines()[1]
        assert "Value error" not in line and " = [" not in line
        field, _, rest = line.strip().partition(" = ")
        assert "." in field and ": " in rest, line


def test_days_in_whole_steps_despite_rounding():
    # 0.7 * 86400 is 60480.00000000001 in floating point: 1008 whole 60-s steps
    assert (0.7 * 86400) % 60 != 0
    assert parse_config({"simulation": {"days": 0.7, "step_s": 60}}).simulation.n_steps == 1008
    assert parse_config({"simulation": {"days": 0.35, "step_s": 120}}).simulation.n_steps == 252
    with pytest.raises(ConfigError, match="is not a whole number of 600-s steps"):
        parse_config({"simulation": {"days": 0.7 + 1e-6}})
    with pytest.raises(ConfigError, match="shorter than one 600-s step"):
        parse_config({"simulation": {"days": 1e-12}})


def test_a_day_count_in_whole_steps_is_accepted_at_every_step_length():
    for step_s in (60, 120, 300, 600, 900, 1200, 1800, 3600):
        for n in [*range(1, 366 * 86400 // step_s + 1, 997), 366 * 86400 // step_s]:
            cfg = parse_config({"simulation": {"days": n * step_s / 86400, "step_s": step_s}})
            assert cfg.simulation.n_steps == n


def test_non_finite_values_name_the_field_and_show_the_value():
    for value, shown in ((float("nan"), "nan"), (float("inf"), "inf"), (-float("inf"), "-inf")):
        with pytest.raises(ConfigError) as err:
            parse_config({"simulation": {"days": value}}, "test.toml")
        assert f"simulation.days = {shown}: not a finite number" in str(err.value)
        assert "366" not in str(err.value)


def test_toml_nan_and_inf_are_rejected(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("[fridge]\ncapacitance_j_per_c = inf\n[house]\nc_air_j_per_c = nan\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert "fridge.capacitance_j_per_c = inf: not a finite number" in str(err.value)
    assert "house.c_air_j_per_c = nan: not a finite number" in str(err.value)


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"simulation": {"days": True}}, "simulation.days = true: should be a valid number"),
        ({"controller": {"horizon_steps": "144"}},
         'controller.horizon_steps = "144": should be a valid integer'),
        ({"controller": {"horizon_steps": 144.0}}, "should be a valid integer"),
        ({"pv": {"n_panels": False}}, "pv.n_panels = false"),
        ({"battery": {"capacity_wh": "5400"}}, 'battery.capacity_wh = "5400"'),
        ({"weather": {"fill_gaps": 1}}, "weather.fill_gaps = 1: should be a valid boolean"),
    ],
)
def test_no_silent_coercion(data, needle):
    with pytest.raises(ConfigError) as err:
        parse_config(data, "test.toml")
    assert needle in str(err.value)


def test_an_int_is_still_a_float(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("[simulation]\ndays = 7\n[battery]\ncapacity_wh = 6000\n")
    cfg = load_config(path)
    assert cfg.simulation.days == 7.0 and isinstance(cfg.simulation.days, float)
    assert cfg.battery.capacity_wh == 6000.0


def _non_default_scenario() -> ScenarioConfig:
    return ScenarioConfig().updated(
        simulation={"days": 0.7, "step_s": 60, "shortfall": "shed_secondary",
                    "start": "2017-09-12T06:00:00+00:00"},
        battery={"rate_basis": "energy_per_step_wh", "capacity_wh": 100_000,
                 "initial_energy_wh": 100_000},
        controller={"weights": "paper", "solver": "hybrid"},
        faults={"seed": 7, "solver_failure_rate": 0.1},
    )


def test_round_trips_keep_working(tmp_path):
    cfg = _non_default_scenario()
    assert cfg.simulation.shortfall == "shed_secondary"
    assert cfg.simulation.start.utcoffset() is not None
    assert ScenarioConfig.model_validate(cfg.model_dump()) == cfg
    # what a worker process receives: datetimes and enums as strings
    shipped = cfg.model_dump(mode="json")
    assert isinstance(shipped["simulation"]["start"], str)
    assert ScenarioConfig.model_validate(shipped) == cfg
    assert ScenarioConfig.model_validate_json(cfg.model_dump_json()) == cfg
    assert cfg.updated(battery={"eta_charge": 0.95}).battery.eta_charge == 0.95
    assert cfg.updated() == cfg
    path = tmp_path / "s.toml"
    path.write_text(to_toml(cfg))
    assert load_config(path) == cfg


def test_config_show_states_every_range():
    lines = to_toml(ScenarioConfig()).splitlines()
    assert "capacitance_j_per_c = 8937.4  # C_fr [J/degC], range [100, 1e7]" in lines
    assert "days = 7.0  # simulated period [d], range (0, 366]" in lines
    assert any(line.startswith("capacity_wh = 5400.0") and "range [100, 1e6]" in line
               for line in lines)
    assert any(line.startswith('path = ""') and "at most 4096 characters" in line
               for line in lines)


EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_example_is_a_valid_configuration(path):
    assert isinstance(load_config(path), ScenarioConfig)


@pytest.mark.parametrize(("name", "steps", "zeta"),
                         [("lookahead_36h.toml", 216, 150.0), ("lookahead_72h.toml", 432, 300.0)])
def test_a_lookahead_example_plans_its_hours_with_zeta_scaled(name, steps, zeta):
    # the comments of the files state these; PRIORITY's 100 scaled by N / 144
    cfg = load_config(EXAMPLES / name)
    model = controller_model(cfg)
    assert cfg.controller.horizon_steps == steps and model.n == steps
    assert model.weights.zeta == pytest.approx(zeta)
