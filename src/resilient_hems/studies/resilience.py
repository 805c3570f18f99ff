"""Every outage start in a year: outages of ``days`` days starting at local midnight on every
(k-th) day of the weather's year, for a grid of PV + battery sizes and controllers, and what
share of them each size rides through (``resilience_results``).

Each (size, controller, window) is one task: :func:`run_window`, a pure function of its
:class:`WindowTask` and the year's weather (read and put on the simulation step once, and
scattered to the workers, so no task reads a file). A task is keyed by a hash of what
determines its result (:func:`task_key`: the full scenario TOML, the controller, the package
version and a digest of the weather), and its row goes to the Parquet dataset
``DIR/windows.parquet`` as tasks complete. A task that raises is recorded (status
``error``, the exception's type, text and place) and the study goes on.

How the tasks run (in this process or on Dask, resumable after a kill, interruptible with
:class:`StudyInterrupted`) is ``studies.engine``, shared with ``hems study forecast-error``;
the names a caller needs (``Engine``, ``StudyInterrupted``) are in ``studies.engine``.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from resilient_hems.config import ConfigError, ScenarioConfig, to_toml
from resilient_hems.results import write_json
from resilient_hems.studies.engine import (
    Engine,
    Notes,
    Plan,
    Progress,
    TaskRunner,
    VariantRunTask,
    check_variants,
    task_row,
)
from resilient_hems.studies.resilience_results import (
    WINDOW_COLUMN_TYPES,
    Target,
    cheapest_answer,
    month_table,
    size_table,
)
from resilient_hems.studies.scenario import (
    Scenario,
    Sections,
    extended_or_error,
    run_scenario,
    scenario_or_error,
    shared_exogenous,
    with_options,
)
from resilient_hems.systems import PAPER_SIZES, System
from resilient_hems.weather import (
    BUNDLED_YEAR,
    infer_step_s,
    read_weather,
    resample_weather,
)

PACKAGE_VERSION = version("resilient-hems")



@dataclass(frozen=True)
class ResilienceSpec:
    """What a year study covers: ``days``-day outages [d] starting every ``every_days`` days
    [d], for ``sizes`` x ``controllers`` (variant names), on ``base``'s scenario; a window
    counts as served within tolerance at most ``tolerance_h`` h/day not served [h/day]."""

    base: ScenarioConfig = field(default_factory=ScenarioConfig)
    sizes: tuple[System, ...] = tuple(PAPER_SIZES.values())
    controllers: tuple[str, ...] = ("baseline", "mpc")
    days: float = 7.0
    every_days: int = 1
    tolerance_h: float = 0.25

    def __post_init__(self) -> None:
        check_variants(self.controllers)
        names = [s.name for s in self.sizes]
        if len(set(names)) != len(names) or not names:
            raise ValueError(f"sizes need distinct names, got {names}")
        if self.every_days < 1 or not self.days > 0 or self.tolerance_h < 0:
            raise ValueError("every_days >= 1, days > 0 and tolerance_h >= 0 are required")


@dataclass(frozen=True)
class WindowTask(VariantRunTask):
    """One outage window of one size with one controller. ``scenario`` is the scenario the
    task runs, or None when it could not be built (``invalid`` says why)."""

    key: str
    size: System
    controller: str
    start: str  # ISO 8601 with UTC offset, first step
    end: str  # ISO 8601, the end of the last step
    days: float  # [d]
    scenario: Scenario | None
    invalid: str = ""

    def meta(self) -> dict[str, Any]:
        return {
            "key": self.key, "size": self.size.name, "panels": self.size.panels,
            "strings": self.size.strings, "cost_usd": float(self.size.cost_usd),
            "controller": self.controller, "start": self.start, "end": self.end,
            "month": int(self.start[5:7]), "days": float(self.days),
            "package_version": PACKAGE_VERSION, **self.provenance(),
        }


@dataclass(frozen=True)
class ResilienceResult:
    """The study's summary (as written to summary.json), its rows (one per task of this
    study), and how many tasks this invocation ran and found done on disk."""

    summary: dict[str, Any]
    rows: pd.DataFrame
    computed: int
    skipped: int


def study_base(cfg: ScenarioConfig) -> ScenarioConfig:
    """``cfg`` on the bundled year unless it names its own weather file (the year's missing
    last 15 minutes are held from its last row, with a warning where a window uses them:
    ``weather.validation``; gaps are filled only if the scenario asks)."""
    return with_options(cfg, year_weather(cfg))


def year_weather(cfg: ScenarioConfig) -> list[tuple[str, Sections]]:
    """What :func:`study_base` does to ``cfg``, as a layer of a task's scenario
    (``scenario.resolve_scenario``): none when ``cfg`` names its own weather file."""
    return [] if cfg.weather.path else [("the year's weather",
                                         {"weather": {"path": BUNDLED_YEAR}})]


def load_weather(cfg: ScenarioConfig) -> pd.DataFrame:
    """The scenario's weather, read once and on the simulation step (as ``build_exogenous``
    reads and resamples it, so that a task given it computes what it would alone)."""
    weather = read_weather(cfg.weather.path or None, fill_gaps=cfg.weather.fill_gaps,
                           latitude_deg=cfg.site.latitude_deg,
                           longitude_deg=cfg.site.longitude_deg)
    step = cfg.simulation.step_s
    return weather if infer_step_s(weather) == step else resample_weather(weather, step)


def weather_sha256(weather: pd.DataFrame) -> str:
    """A digest of the weather's times, columns and values: part of every task's key, so a
    changed weather file is never answered from rows computed on the old one."""
    h = hashlib.sha256()
    h.update(",".join(map(str, weather.columns)).encode())
    h.update(str(weather.index.tz).encode())
    h.update(np.ascontiguousarray(weather.index.asi8).tobytes())
    h.update(np.ascontiguousarray(weather.to_numpy(dtype=float)).tobytes())
    return h.hexdigest()


def window_starts(weather: pd.DataFrame, every_days: int) -> pd.DatetimeIndex:
    """Local midnight (the data's UTC offset) of every ``every_days``-th day of the year of
    the weather's first row, from 1 January. Windows reaching past 31 December run on the
    data's padding (``weather.select_period``: the same year's January)."""
    year = weather.index[0].year
    return pd.date_range(pd.Timestamp(year=year, month=1, day=1),
                         pd.Timestamp(year=year, month=12, day=31),
                         freq=f"{every_days}D", tz=weather.index.tz)


def task_key(scenario_toml: str, controller: str, weather_digest: str) -> str:
    """The task's identity: a SHA-256 of the scenario's full TOML, the controller variant,
    the package version and the weather digest (32 hex digits)."""
    material = json.dumps({"scenario": scenario_toml, "controller": controller,
                           "package_version": PACKAGE_VERSION, "weather": weather_digest},
                          sort_keys=True)
    return hashlib.sha256(material.encode()).hexdigest()[:32]


def make_tasks(spec: ResilienceSpec, base: ScenarioConfig, weather: pd.DataFrame,
               weather_digest: str) -> list[WindowTask]:
    """Every (size, controller, window) of the study, in that order, each resolved as
    ``scenario.resolve_scenario`` would: ``base``, the size as in ``hems sizing``, the
    controller, the year's weather unless ``base`` names a file (these once per size and
    controller), the window (``scenario.extend_scenario``). A task whose layers do not make
    a valid scenario has ``scenario=None`` (recorded as an error, not run)."""
    tasks = []
    span = pd.Timedelta(days=spec.days)
    for size in spec.sizes:
        sized = {c: scenario_or_error(base, c, system=size, options=year_weather(base))
                 for c in spec.controllers}
        for start in window_starts(weather, spec.every_days):
            window = window_layer(start, spec.days)
            for controller in spec.controllers:
                scenario, invalid = extended_or_error(*sized[controller], [window])
                toml = to_toml(scenario.config) if scenario is not None else json.dumps(
                    {"base": to_toml(base), "size": repr(size), "start": start.isoformat(),
                     "days": spec.days})
                tasks.append(WindowTask(task_key(toml, controller, weather_digest), size,
                                        controller, start.isoformat(),
                                        (start + span).isoformat(), spec.days, scenario,
                                        invalid))
    return tasks


def window_layer(start: pd.Timestamp, days: float) -> tuple[str, Sections]:
    """A study's outage window as a layer of its scenarios (``scenario.resolve_scenario``)."""
    return f"window {start.isoformat()}", {"simulation": {"start": start.to_pydatetime(),
                                                          "days": days}}


def run_window(task: WindowTask, weather: pd.DataFrame) -> dict[str, Any]:
    """Run one task and return its row (``engine.task_row``): the task's keys, status ``ok``
    and the run's flat metrics (``run_scenario``, on the inputs this process shares between
    the windows of ``weather``, ``scenario.shared_exogenous``), or status ``error`` with the
    exception; never raises."""

    def compute() -> dict[str, Any]:
        if task.scenario is None:
            raise ConfigError(task.invalid)
        exogenous = shared_exogenous(task.scenario.config, weather)
        return run_scenario(task.scenario, weather, exogenous=exogenous).metrics

    return task_row(task.meta(), compute)


def run_resilience(
    spec: ResilienceSpec,
    out: Path,
    engine: Engine | None = None,
    progress: Progress | None = None,
    *,
    weather: pd.DataFrame | None = None,
    target: Target | None = None,
    target_controller: str = "mpc",
    notes: Notes | None = None,
) -> ResilienceResult:
    """Run (or finish) the study into ``out``: ``windows.parquet``, ``summary.json`` (the
    per-size table, the month table, and with ``target`` the cheapest sizes) and the
    figures. ``weather`` replaces the scenario's (already on the simulation step);
    ``notes`` is told of damaged parts set aside (``store.TaskStore``). Raises OutputError for
    an ``out`` that cannot be a folder, :class:`SchedulerError` for a scheduler that cannot
    be used (before anything is read), :class:`StudyInterrupted` on a KeyboardInterrupt."""
    t0 = time.perf_counter()
    runner = TaskRunner(out, "windows.parquet", run_window, engine, label="resilience",
                        column_types=WINDOW_COLUMN_TYPES, notes=notes)
    base = study_base(spec.base)

    def plan() -> Plan:
        year = load_weather(base) if weather is None else weather
        return Plan(make_tasks(spec, spec.base, year, weather_sha256(year)), year, spec.base)

    with runner.interruptible():
        done = runner.run(plan, progress)
        rows, tasks = done.rows, done.plan.tasks
        summary = _summary(spec, base, rows, len(tasks), done.computed,
                           time.perf_counter() - t0, done.plan.shared)
        if target is not None:
            summary["cheapest"] = cheapest_answer(summary["sizes"], target,
                                                  target_controller, spec.controllers)
        write_json(out / "summary.json", summary)
        from resilient_hems.report.resilience_figures import resilience_figures

        by_cost = sorted(spec.sizes, key=lambda s: (s.cost_usd, s.name))
        resilience_figures(out, summary["sizes"], summary["by_month"],
                           [s.name for s in by_cost], list(spec.controllers))
    return ResilienceResult(summary, rows, done.computed, done.skipped)


def _summary(spec: ResilienceSpec, base: ScenarioConfig, rows: pd.DataFrame, n_tasks: int,
             computed: int, wall_s: float, weather: pd.DataFrame) -> dict[str, Any]:
    sizes = [s.name for s in spec.sizes]
    starts = window_starts(weather, spec.every_days)
    return {
        "study": {
            "days": spec.days, "every_days": spec.every_days, "windows": len(starts),
            "first_start": starts[0].isoformat(), "last_start": starts[-1].isoformat(),
            "tolerance_h": spec.tolerance_h, "controllers": list(spec.controllers),
            "sizes": [{"size": s.name, "panels": s.panels, "strings": s.strings,
                       "cost_usd": s.cost_usd} for s in spec.sizes],
            "weather": base.weather.path, "step_s": base.simulation.step_s,
            "tasks": n_tasks, "tasks_ok": int((rows["status"] == "ok").sum()),
            "tasks_error": int((rows["status"] != "ok").sum()),
            "computed_now": computed, "wall_s": wall_s, "package_version": PACKAGE_VERSION,
        },
        "sizes": size_table(rows, sizes, spec.controllers, spec.tolerance_h),
        "by_month": month_table(rows, sizes, spec.controllers),
    }
