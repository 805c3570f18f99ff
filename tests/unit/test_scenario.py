"""The one scenario resolver (``studies.scenario.resolve_scenario``): its layers' order, what
it says of a value it replaces, and a provenance complete enough to rebuild the scenario."""

from __future__ import annotations

import json

import pytest

from resilient_hems.config import (
    ConfigError,
    ControllerConfig,
    ScenarioConfig,
    load_config,
    to_toml,
)
from resilient_hems.control.factory import VARIANTS
from resilient_hems.studies.scenario import (
    BASE_LAYERS,
    extend_scenario,
    extended_or_error,
    replay,
    resolve_scenario,
    scenario_or_error,
    with_options,
)
from resilient_hems.systems import PAPER_SIZES

USER_TOML = """
[controller]
weights = "priority"
horizon_steps = 144

[battery]
capacity_wh = 9000.0
min_energy_wh = 2700.0
initial_energy_wh = 9000.0

[faults]
seed = 7
"""


@pytest.fixture(scope="module")
def user(tmp_path_factory):
    path = tmp_path_factory.mktemp("toml") / "house.toml"
    path.write_text(USER_TOML)
    return load_config(path)


def test_the_layers_come_in_the_issues_order(user):
    window = ("window", {"simulation": {"days": 2.0}, "controller": {"weights": "priority"}})
    s = resolve_scenario(user, "mpc_paper", system=PAPER_SIZES["C"], options=[window])
    assert [layer.source for layer in s.layers] == [
        "defaults", "the configuration", "size C", "controller mpc_paper", "window"]
    # the TOML's values, then the size's over them, the variant's, and the options' last
    assert s.layers[1].fields["battery.capacity_wh"] == 9000.0
    assert s.config.battery.capacity_wh == PAPER_SIZES["C"].overrides()["battery"]["capacity_wh"]
    assert s.config.controller.controller_model == "paper"  # the variant's
    assert s.config.controller.weights == "priority"  # an option wins over the variant
    assert s.config.simulation.days == 2.0 and s.config.faults.seed == 7  # the TOML's kept


def test_each_replaced_value_of_the_toml_is_one_line(user):
    weather = ("the command line", {"faults": {"seed": 3}})
    lines = resolve_scenario(user, "mpc_paper", options=[weather]).replaced()
    assert lines == [
        'controller mpc_paper sets controller.weights = "paper" over the configuration\'s '
        '"priority"',
        "the command line sets faults.seed = 3 over the configuration's 7",
    ]
    # a value the file did not give, or one set to what the file says, is not replaced
    assert resolve_scenario(user, "mpc").replaced() == []
    same = ("the command line", {"faults": {"seed": 7}})
    assert resolve_scenario(user, "mpc", options=[same]).replaced() == []
    # a configuration rebuilt since it was read (``updated``) counts every field as given:
    # the studies therefore resolve from the configuration as read, the year's weather a
    # layer of its own (``resilience.year_weather``)
    rebuilt = resolve_scenario(user.updated(faults={}), "mpc_paper").replaced()
    assert rebuilt[0] == lines[0] and len(rebuilt) == 2  # and the loss model's default


@pytest.mark.parametrize("variant", sorted(VARIANTS))
@pytest.mark.parametrize("size", ["A", "F"])
def test_the_provenance_rebuilds_the_scenario_exactly(user, variant, size):
    options = [("window", {"simulation": {"start": "2017-03-01T00:00:00-05:00", "days": 3.0}}),
               ("forecaster noisy 30 %", {"forecast": {"kind": "noisy", "pv_error_pct": 30.0}})]
    s = resolve_scenario(user, variant, system=PAPER_SIZES[size], options=options)
    whole = json.loads(json.dumps(s.provenance()))  # as written to a file
    assert to_toml(replay(ScenarioConfig(), whole["layers"])) == to_toml(s.config)
    # a study's row: the layers after its base, which the folder's config.toml holds
    row = json.loads(s.layers_json())
    assert row["controller"] == variant
    assert to_toml(replay(user, row["layers"])) == to_toml(s.config)
    assert len(row["layers"]) == len(s.layers) - BASE_LAYERS


def test_a_bad_option_is_a_config_error_naming_its_layer(user):
    with pytest.raises(ConfigError, match=r"(?s)the command line.*sensor_noise_c = -1.0"):
        resolve_scenario(user, "mpc", options=[
            ("the command line", {"faults": {"sensor_noise_c": -1.0}})])
    with pytest.raises(ValueError, match="unknown controller 'mpc_typo'"):
        resolve_scenario(user, "mpc_typo")


def test_no_variant_changes_what_the_exogenous_series_depend_on():
    """``hems reproduce`` builds one set of exogenous series for all its variants
    (``with_options``): a variant may set only [controller] fields, the horizon excepted."""
    for v in VARIANTS.values():
        assert set(v.overrides) <= set(ControllerConfig.model_fields) - {"horizon_steps"}


def test_with_options_is_the_scenario_without_its_variant(user):
    options = [("the command line", {"faults": {"seed": 3}})]
    shared = with_options(user, options)
    for name in ("mpc", "mpc_paper", "baseline"):
        s = resolve_scenario(user, name, options=options)
        assert s.config.model_dump(exclude={"controller"}) == shared.model_dump(
            exclude={"controller"})


@pytest.mark.parametrize("variant", ["baseline", "mpc", "mpc_paper"])
@pytest.mark.parametrize("size", [None, "A", "F"])
def test_a_scenario_extended_by_a_layer_is_the_scenario_resolved_whole(user, variant, size):
    """What the studies do (the layers below the window once per size and controller, the
    window per task) is resolve_scenario with every layer: the same configuration, TOML
    (hence task key), layers and provenance."""
    system = None if size is None else PAPER_SIZES[size]
    below = [("the year's weather", {"weather": {"path": "year.csv"}})]
    window = ("window 2017-07-01", {"simulation": {"start": "2017-07-01T13:20:00-05:00",
                                                   "days": 7.0}})
    whole = resolve_scenario(user, variant, system=system, options=[*below, window])
    head = resolve_scenario(user, variant, system=system, options=below)
    for extended in (extend_scenario(head, [window]),
                     extended_or_error(*scenario_or_error(user, variant, system=system,
                                                          options=below), [window])[0]):
        assert extended is not None
        assert extended.config == whole.config
        assert to_toml(extended.config) == to_toml(whole.config)
        assert extended.layers == whole.layers and extended.run == whole.run
        assert extended.layers_json() == whole.layers_json()
        assert extended.provenance() == whole.provenance()
    assert head.config.simulation.start != whole.config.simulation.start  # not in the head


def test_an_invalid_layer_on_top_says_what_resolving_it_whole_says(user):
    bad = ("window", {"simulation": {"days": -1.0}})
    whole, message = scenario_or_error(user, "mpc", system=PAPER_SIZES["A"], options=[bad])
    assert whole is None and "days" in message
    head = scenario_or_error(user, "mpc", system=PAPER_SIZES["A"])
    assert extended_or_error(*head, [bad]) == (None, message)
    # a size that is not a valid scenario fails below the window, with its own message
    from resilient_hems.systems import System

    huge = System("huge", 500, 1)
    whole = scenario_or_error(user, "mpc", system=huge, options=[bad])
    assert whole[0] is None
    assert extended_or_error(*scenario_or_error(user, "mpc", system=huge), [bad]) == whole
