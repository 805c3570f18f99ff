"""One scenario, one controller variant, one run: the unit task of every study, and the one
function that resolves a scenario's configuration.

:func:`resolve_scenario` applies the configuration's layers once, in one order: the
defaults, the user's TOML (a configuration as ``config.load_config`` read it, which
remembers the fields its file gave), a system size (``systems.System.apply``), the
controller variant's ``[controller]`` overrides (``control.factory.resolve``), then the
command line's and the study's options (``--inject``, ``--weather``, a study's window, its
forecaster or sensing configuration), each a named layer. The :class:`Scenario` it returns
is the resolved configuration with its variant and the layers that made it
(:meth:`Scenario.provenance`: what each layer set, and each value of the user's TOML a
later layer replaced, in one line each: :meth:`Scenario.replaced`).

:func:`run_scenario` is a pure function of picklable inputs (a :class:`Scenario` and
optionally a weather frame) with no module-level state, so it can run in any worker process
(``hems simulate``, ``hems reproduce``, ``hems sizing``, ``hems resilience``, ``hems study``
and the bench all resolve through :func:`resolve_scenario`). From the resolved scenario come
the exogenous series (``build_exogenous``), the supervised controller (``make_controller``)
and, in ``sim.loop.run_closed_loop``, the simulated house, the forecaster (``[forecast]``),
the estimator (``[estimator]``), the fault wrappers (``[faults]``) and the sink. What a run
writes as its provenance is the scenario's: ``hems reproduce`` and ``hems simulate`` in
``metrics_<variant>.json`` (``config_toml`` and ``provenance``), ``hems sizing`` in each
run's marker, the studies on the task engine in each row (``scenario_layers``: the layers
after the study's base, whose TOML is the folder's ``config.toml``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from resilient_hems.config import ConfigError, ScenarioConfig, parse_config
from resilient_hems.control.factory import VariantRun, make_controller, resolve
from resilient_hems.exogenous import Exogenous, build_exogenous
from resilient_hems.metrics import run_metrics
from resilient_hems.sim.loop import Progress, run_closed_loop
from resilient_hems.sim.record import FrameSink, ParquetSink
from resilient_hems.systems import System

Sections = Mapping[str, Mapping[str, Any]]
"""Fields of some sections of a scenario, by section: ``{"faults": {"seed": 3}}``."""


@dataclass(frozen=True)
class Layer:
    """One layer of a scenario's configuration: where it comes from and the fields it sets
    (``"section.field"`` -> value, as ``model_dump(mode="json")`` gives it)."""

    source: str
    fields: Mapping[str, Any]

    def as_json(self) -> dict[str, Any]:
        return {"source": self.source, "sets": dict(self.fields)}


def _flat(config: ScenarioConfig, sections: Sections) -> dict[str, Any]:
    """``sections``' fields as ``config`` holds them (validated, JSON-able), dotted."""
    dumped = config.model_dump(mode="json")
    return {f"{s}.{name}": dumped[s][name] for s, fields in sections.items() for name in fields}


def given_fields(config: ScenarioConfig) -> dict[str, Any]:
    """The fields the file of a configuration as read gave (every field of a section the
    file gave as a whole list, e.g. ``[[loads.secondary]]``); every field for one rebuilt
    since (``ScenarioConfig.updated`` validates a whole dump), so resolve from the
    configuration as read and give what a study changes as layers."""
    given = {s: getattr(config, s).model_fields_set for s in config.model_fields_set}
    return _flat(config, given)


DEFAULTS_LAYER = "defaults"
TOML_LAYER = "the configuration"
BASE_LAYERS = 2
"""The defaults and the user's TOML: the layers a study's base holds (its ``config.toml``)."""


@dataclass(frozen=True)
class Scenario:
    """A resolved scenario: the configuration as its controller variant runs it
    (``run``) and the layers that made it, in the order they were applied."""

    run: VariantRun
    layers: tuple[Layer, ...]

    @property
    def config(self) -> ScenarioConfig:
        return self.run.config

    @property
    def name(self) -> str:
        """The controller variant's name."""
        return self.run.name

    def replaced(self) -> list[str]:
        """One line for each value the user's TOML set that a later layer replaces with
        another value (``controller mpc_paper sets controller.weights = "paper" over the
        configuration's "priority"``)."""
        given = next((layer.fields for layer in self.layers if layer.source == TOML_LAYER), {})
        lines = []
        for layer in self.layers:
            if layer.source in (DEFAULTS_LAYER, TOML_LAYER):
                continue
            for name, value in layer.fields.items():
                if name in given and given[name] != value:
                    lines.append(f"{layer.source} sets {name} = {json.dumps(value)} over the "
                                 f"configuration's {json.dumps(given[name])}")
        return lines

    def provenance(self, after: int = 0) -> dict[str, Any]:
        """The variant, the layers from the ``after``-th on (what each set) and the lines
        of :meth:`replaced`: with the TOML of the layers before, the whole resolution."""
        return {"controller": self.name,
                "layers": [layer.as_json() for layer in self.layers[after:]],
                "replaced": self.replaced()}

    def layers_json(self, after: int = BASE_LAYERS) -> str:
        """:meth:`provenance` from the ``after``-th layer as one line of JSON: what a
        study's row records beside the folder's ``config.toml`` (its base)."""
        return json.dumps(self.provenance(after), sort_keys=True, separators=(",", ":"))


def resolve_scenario(config: ScenarioConfig, controller: str, *,
                     system: System | None = None,
                     options: Sequence[tuple[str, Sections]] = ()) -> Scenario:
    """``config`` (the defaults and the user's TOML, as ``config.load_config`` read it) with
    ``system``'s PV and battery, then controller variant ``controller``'s overrides, then
    each of ``options`` (a layer's name and the fields it sets: the command line's, a
    study's), in order, each validated: a ConfigError names the layer, the field, the value
    and the rule; a ValueError naming the known ones for an unknown variant."""
    layers = [Layer(DEFAULTS_LAYER, {}), Layer(TOML_LAYER, given_fields(config))]
    cfg = config
    if system is not None:
        cfg = system.apply(cfg)
        layers.append(Layer(f"size {system.name}", _flat(cfg, system.overrides())))
    run = resolve(cfg, controller)
    layers.append(Layer(f"controller {controller}",
                        _flat(run.config, {"controller": run.variant.overrides})))
    cfg = run.config
    for source, sections in options:
        cfg = _with(cfg, source, sections)
        layers.append(Layer(source, _flat(cfg, sections)))
    return Scenario(VariantRun(run.variant, cfg), tuple(layers))


def _with(cfg: ScenarioConfig, source: str, sections: Sections) -> ScenarioConfig:
    data = cfg.model_dump()
    for section, fields in sections.items():
        data[section] = {**data[section], **fields}
    return parse_config(data, source)


def with_options(config: ScenarioConfig, options: Sequence[tuple[str, Sections]]
                 ) -> ScenarioConfig:
    """``config`` with ``options``' layers and no variant's: what a folder of runs of
    several variants shares (``hems reproduce``'s ``config.toml``, the exogenous series,
    which no variant's ``[controller]`` overrides change)."""
    for source, sections in options:
        config = _with(config, source, sections)
    return config


def replay(base: ScenarioConfig, layers: Sequence[Mapping[str, Any]]) -> ScenarioConfig:
    """The configuration ``layers`` (:meth:`Scenario.provenance`'s ``layers``, e.g. a study
    row's ``scenario_layers``) make on top of ``base`` (a study folder's ``config.toml``; the
    defaults for a whole provenance): each layer's fields set in order, validated once."""
    data = base.model_dump(mode="json")
    for layer in layers:
        for name, value in layer["sets"].items():
            section, field = name.split(".", 1)
            data[section][field] = value
    return parse_config(data, "a scenario's provenance")


def scenario_or_error(config: ScenarioConfig, controller: str, *,
                      system: System | None = None,
                      options: Sequence[tuple[str, Sections]] = ()
                      ) -> tuple[Scenario | None, str]:
    """:func:`resolve_scenario`, or None and the ConfigError's message where the layers do
    not make a valid scenario (a study records such a task as failed, without running it)."""
    try:
        return resolve_scenario(config, controller, system=system, options=options), ""
    except ConfigError as err:
        return None, str(err)


@dataclass(frozen=True)
class RunResult:
    """A run's time series (the step records), its flat metrics and its provenance
    (:meth:`Scenario.provenance`)."""

    timeseries: pd.DataFrame
    metrics: dict[str, Any]
    provenance: dict[str, Any]


def run_scenario(
    scenario: Scenario,
    weather: pd.DataFrame | None = None,
    *,
    exogenous: Exogenous | None = None,
    progress: Progress | None = None,
    parquet: Path | None = None,
) -> RunResult:
    """Simulate ``scenario`` (:func:`resolve_scenario`) on ``weather`` (default: the
    configuration's).

    ``exogenous`` reuses series already built from the same configuration and weather;
    ``parquet`` also writes the records to that file as the run goes."""
    cfg = scenario.config
    exo = build_exogenous(cfg, weather) if exogenous is None else exogenous
    sink = FrameSink() if parquet is None else ParquetSink(parquet)
    ts = run_closed_loop(cfg, make_controller(scenario.run), exo, progress, sink)
    sim = cfg.simulation
    return RunResult(ts, run_metrics(ts, sim.step_s, cfg.fridge.t_low_c, cfg.fridge.t_high_c,
                                     food=cfg.food_safety.rules()),
                     scenario.provenance())
