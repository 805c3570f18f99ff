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

A study's tasks share what does not depend on their window: :func:`extend_scenario` adds the
window's layer to a scenario resolved once per size and controller (the same scenario, layer
for layer, as resolving it whole), and :func:`shared_exogenous` gives a task the exogenous
series ``build_exogenous`` would, bit for bit, from a year of them computed once per process
(a bounded cache, the one module-level state here: it changes no result, only its cost).
"""

from __future__ import annotations

import json
import threading
import warnings
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from resilient_hems.config import ConfigError, ScenarioConfig, parse_config
from resilient_hems.control.factory import VariantRun, make_controller, resolve
from resilient_hems.exogenous import (
    Exogenous,
    PeriodParts,
    build_exogenous,
    clear_sky,
    clearsky_model_pv_wh,
    exogenous_of,
)
from resilient_hems.metrics import run_metrics
from resilient_hems.models.house import (
    HouseGeometry,
    HouseModel,
    house_geometry,
    house_inputs,
    warmed_up_states,
)
from resilient_hems.models.loads import secondary_demand_w
from resilient_hems.models.pv import array_irradiance_w_m2, pv_energy_wh
from resilient_hems.sim.loop import Progress, run_closed_loop
from resilient_hems.sim.record import FrameSink, ParquetSink
from resilient_hems.systems import System
from resilient_hems.weather import WeatherError, infer_step_s, select_period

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
    return extend_scenario(Scenario(run, tuple(layers)), options)


def extend_scenario(scenario: Scenario, options: Sequence[tuple[str, Sections]]
                    ) -> Scenario:
    """``scenario`` with ``options``' layers on top, in order, each validated: what
    :func:`resolve_scenario` gives with ``options`` after those that made ``scenario`` (it
    applies its options so, one after the other), without resolving the layers below again
    (a study's tasks of one size and controller differ only by their window)."""
    cfg, layers = scenario.config, list(scenario.layers)
    for source, sections in options:
        cfg = _with(cfg, source, sections)
        layers.append(Layer(source, _flat(cfg, sections)))
    return Scenario(VariantRun(scenario.run.variant, cfg), tuple(layers))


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


def extended_or_error(scenario: Scenario | None, invalid: str,
                      options: Sequence[tuple[str, Sections]]) -> tuple[Scenario | None, str]:
    """:func:`extend_scenario` on what :func:`scenario_or_error` gave (``scenario``, or None
    and its message ``invalid``): the same as :func:`scenario_or_error` with the options
    given below and ``options`` after them, each task's layers resolved once."""
    if scenario is None:
        return None, invalid
    try:
        return extend_scenario(scenario, options), ""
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
                                     food=cfg.food_safety.rules(),
                                     always_on_w=cfg.loads.always_on_w),
                     scenario.provenance())


# -- what the tasks of one process share ---------------------------------------------------------

SHARE_AFTER = 8
"""Windows of one weather frame a process computes alone before it computes the frame's year
of series for the rest to slice (which costs about ten windows' inputs): a study of a few
tasks never pays for it."""
SHARED_STRETCHES = 2
"""Weather frames (each with the configuration its step series depend on) whose year of series
a process keeps for :func:`shared_exogenous`: about 10 MB each for a year at 10 min."""
SHARED_PV = 8
"""PV configurations (a study's sizes) kept per weather frame: 0.9 MB each for a year."""
SHARED_WARMUPS = 400
"""House trajectories (from a warmed-up start) kept per weather frame, by window: 37 kB each
for 8 days at 10 min, so a daily-start year's 365 windows fit in 15 MB."""


@dataclass
class _Stretch:
    """The series of one weather frame that do not depend on a window, over its rows and
    one window past them as ``select_period`` pads them (``period``), for the windows to
    slice; PV per configuration and the house per window, kept as they are asked for."""

    period: pd.DataFrame
    index: np.ndarray  # period's times [ns]
    in_data: int  # rows of period that are the weather's own rows, in their order
    clean_end: pd.Timestamp  # a window ending by then uses no row held past the file's end
    house: HouseModel
    geometry: HouseGeometry
    inputs: np.ndarray  # the house's (n, 6)
    secondary_wh: np.ndarray
    sky: pd.DataFrame
    dni_clearsky_w_m2: np.ndarray
    pv: OrderedDict[str, tuple[np.ndarray, np.ndarray]]
    states: OrderedDict[tuple[int, int], np.ndarray]


_STRETCHES: OrderedDict[tuple[Any, ...], list[Any]] = OrderedDict()
"""By weather frame and configuration: [the frame, its stretch (None: none yet, or it cannot
be shared), windows asked for so far]."""
_LOCK = threading.Lock()


def clear_shared_inputs() -> None:
    """Forget what :func:`shared_exogenous` keeps (a test's or a benchmark's fresh start)."""
    with _LOCK:
        _STRETCHES.clear()


def shared_inputs_held() -> dict[str, int]:
    """What :func:`shared_exogenous` keeps now: the weather frames it can share
    (``stretches``), PV configurations and house windows over them all, and the bytes of
    their arrays (``bytes``; the frames themselves, the tasks', not counted)."""
    with _LOCK:
        kept = [s for _, s, _ in _STRETCHES.values() if s is not None]
        arrays = [a for s in kept for a in (
            s.index, s.inputs, s.secondary_wh, s.dni_clearsky_w_m2, s.geometry.f_w,
            s.geometry.f_r, s.geometry.aperture, *(x for pv in s.pv.values() for x in pv),
            *s.states.values())]
        frames = sum(int(s.period.memory_usage(deep=False).sum())
                     + int(s.sky.memory_usage(deep=False).sum()) for s in kept)
        return {"stretches": len(kept), "pv": sum(len(s.pv) for s in kept),
                "warmups": sum(len(s.states) for s in kept),
                "bytes": frames + sum(a.nbytes for a in arrays)}


def _put(cache: OrderedDict[Any, Any], key: Any, value: Any, size: int) -> Any:
    cache[key] = value
    while len(cache) > size:
        cache.popitem(last=False)
    return value


def _stretch_of(cfg: ScenarioConfig, weather: pd.DataFrame, n_total: int) -> _Stretch | None:
    """The weather's stretch, or None when it cannot be shared (not on the simulation
    step, not regular, too short, or a value the house inputs refuse): such a window is
    computed alone, as ``build_exogenous`` does."""
    step, site = cfg.simulation.step_s, cfg.site
    idx = weather.index
    if (len(weather) < 2 or n_total < 2 or not isinstance(idx, pd.DatetimeIndex)
            or idx.tz is None or infer_step_s(weather) != step
            or not (np.diff(idx.as_unit("ns").asi8) == step * 10**9).all()):
        return None
    try:
        with warnings.catch_warnings():  # a window's own warnings are its task's
            warnings.simplefilter("ignore")
            try:  # one window past the end, padded as a window there is
                period = select_period(weather, idx[0], len(weather) + n_total, step)
            except WeatherError:
                period = select_period(weather, idx[0], len(weather), step)
            if not np.array_equal(period.iloc[:len(weather)].to_numpy(dtype=float),
                                  weather.to_numpy(dtype=float), equal_nan=True):
                return None
            house = HouseModel.of(cfg.house, step)
            geometry = house_geometry(period.index, site.latitude_deg, site.longitude_deg,
                                      step)
            inputs = house_inputs(period, house.p, site.latitude_deg, site.longitude_deg,
                                  step, geometry)
            secondary = secondary_demand_w(period.index, cfg.loads.secondary) * step / 3600.0
            sky = clear_sky(period, cfg)
    except (ValueError, WeatherError):  # e.g. a value the house inputs refuse
        return None
    held = weather.attrs.get("held_from")
    clean_end = pd.Timestamp(held) if held else idx[-1] + pd.Timedelta(seconds=step)
    return _Stretch(period, period.index.as_unit("ns").asi8, len(weather), clean_end, house,
                    geometry, inputs, secondary, sky, sky["dni"].to_numpy(dtype=float),
                    OrderedDict(), OrderedDict())


def _stretch(cfg: ScenarioConfig, weather: pd.DataFrame, n_total: int) -> _Stretch | None:
    key = (id(weather), cfg.simulation.step_s, n_total, cfg.site.model_dump_json(),
           cfg.house.model_dump_json(), cfg.loads.model_dump_json())
    held = _STRETCHES.get(key)
    if held is None or held[0] is not weather:  # the frame itself: its id is not reused
        held = _put(_STRETCHES, key, [weather, None, 0], SHARED_STRETCHES)
    _STRETCHES.move_to_end(key)
    held[2] += 1
    if held[2] == SHARE_AFTER + 1:
        held[1] = _stretch_of(cfg, weather, n_total)
    return held[1]


def _window_period(cfg: ScenarioConfig, weather: pd.DataFrame, stretch: _Stretch
                   ) -> tuple[pd.DataFrame, int | None]:
    """The window's rows as ``select_period`` gives them, and where they start in the
    stretch (None: they are not the stretch's rows there). A window inside the data and
    clear of rows held past the file's end is a plain slice of the rows, which
    ``select_period`` would give without a warning; any other is ``select_period``'s own,
    with its warnings, checked against the stretch row by row."""
    sim, step = cfg.simulation, cfg.simulation.step_s
    n = sim.n_steps + cfg.controller.horizon_steps
    idx, td = weather.index, pd.Timedelta(seconds=step)
    t0 = pd.Timestamp(sim.start)
    t0 = t0.tz_localize(idx.tz) if t0.tz is None else t0.tz_convert(idx.tz)
    offset, rest = divmod(t0 - idx[0], td)
    if not rest and offset >= 0 and offset + n <= stretch.in_data and (
            t0 + n * td <= stretch.clean_end):
        period = weather.iloc[offset:offset + n].copy()
        # the index as select_period makes it
        period.index = pd.DatetimeIndex(t0 + pd.to_timedelta(np.arange(n) * step, unit="s"))
        period.attrs = dict(weather.attrs)
        return period, offset
    period = select_period(weather, t0, n, step)
    if rest or offset < 0 or offset + n > len(stretch.period):
        return period, None
    rows = stretch.period.iloc[offset:offset + n]
    same = (np.array_equal(period.index.as_unit("ns").asi8, stretch.index[offset:offset + n])
            and list(period.columns) == list(rows.columns)
            and np.array_equal(period.to_numpy(dtype=float), rows.to_numpy(dtype=float),
                               equal_nan=True))
    return period, offset if same else None


def shared_exogenous(cfg: ScenarioConfig, weather: pd.DataFrame) -> Exogenous:
    """``build_exogenous(cfg, weather)``, bit for bit, for the many windows of one weather
    frame (a study's year, given to every task of a process): what does not depend on the
    window is computed once per frame and configuration and sliced (the PV and its
    clear-sky model per PV configuration, the sun's geometry, the house's model and inputs,
    the clear sky, the secondary demand), the house's warmed-up trajectory once per window
    (it depends on the window's first day; the sizes and controllers of one window share
    it), once the frame has had :data:`SHARE_AFTER` windows computed alone. Kept per
    process, bounded (:data:`SHARED_STRETCHES`, :data:`SHARED_PV`,
    :data:`SHARED_WARMUPS`; least recently used first out), keyed by the frame itself (held
    while kept, so that its identity is not reused) and the configuration's sections the
    series depend on; every task gets its own copies. Weather not on the simulation step is
    resampled by ``build_exogenous``, as it would be alone."""
    sim = cfg.simulation
    n = sim.n_steps + cfg.controller.horizon_steps
    with _LOCK:
        stretch = _stretch(cfg, weather, n)
    if stretch is None:
        return build_exogenous(cfg, weather)
    period, at = _window_period(cfg, weather, stretch)
    if at is None:
        return exogenous_of(cfg, period)
    with _LOCK:
        window = slice(at, at + n)
        pv_key = cfg.pv.model_dump_json()
        pv = stretch.pv.get(pv_key)
        if pv is None:
            whole = stretch.period
            pv = _put(stretch.pv, pv_key, (
                pv_energy_wh(array_irradiance_w_m2(whole, cfg.pv, cfg.site),
                             whole["temp_air"].to_numpy(dtype=float),
                             whole["wind_speed"].to_numpy(dtype=float), cfg.pv, sim.step_s),
                clearsky_model_pv_wh(whole, stretch.sky, cfg)), SHARED_PV)
        stretch.pv.move_to_end(pv_key)
        states = stretch.states.get((at, n))
        if states is None:
            states = _put(stretch.states, (at, n),
                          warmed_up_states(stretch.house, stretch.inputs[window]),
                          SHARED_WARMUPS)
        stretch.states.move_to_end((at, n))
        house, geometry = stretch.house, stretch.geometry
        parts = PeriodParts(
            pv_wh=pv[0][window].copy(), pv_clearsky_model_wh=pv[1][window].copy(),
            dni_clearsky_w_m2=stretch.dni_clearsky_w_m2[window].copy(),
            secondary_wh=stretch.secondary_wh[window].copy(),
            house=replace(house, a=house.a.copy(), b=house.b.copy(), ad=house.ad.copy(),
                          bd=house.bd.copy()),
            house_geometry=HouseGeometry(geometry.f_w[window].copy(),
                                         geometry.f_r[window].copy(),
                                         geometry.aperture[window].copy()),
            house_states=states.copy())
    return exogenous_of(cfg, period, parts)
