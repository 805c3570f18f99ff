"""Sensitivity to forecast errors (the paper's future work, measured): the same outage
windows with the controllers planning from forecasts of known error, and what that does to
the fridge, the secondary loads and the food (``hems study forecast-error``).

The grid
    forecaster configurations x controllers (by default ``baseline``, ``mpc`` and
    ``mpc_robust``, the MPC's robust option) x windows; one task each, one closed-loop run
    (``run_scenario``), one row.

    Forecaster configurations (``[forecast]`` of each task's scenario; the loop builds the
    forecaster from it, ``forecast.factory``):

    * ``perfect``: the truth (the paper's setting); ``error_pct`` 0.
    * ``persistence``, mode ``yesterday_scaled``: yesterday's measured PV scaled by the
      recent clear-sky index; ``clearsky``: pvlib's clear sky times the measured index.
      They have no error level of their own: ``error_pct`` is NaN, and their place on the
      error axis is their *measured* error (``pv_error_measured_pct``, below).
    * ``noisy`` at ``pv_error_pct`` 0, 10, 20, 30 and 50 % (``error_pct``: the RMSE of the
      PV forecast at 24 h lead in % of the RMS of the true PV), seeds 0..4 (``[forecast]
      seed``: the draw of the error).

    ``perfect``, ``persistence`` and ``clearsky`` are deterministic: one run each, recorded
    as seed 0. So is ``noisy`` at 0 %: its forecast is the truth bit for bit whatever the
    seed (``forecast.noisy``), so it runs once, seed 0, too; five identical runs would only
    cost time. It is kept beside ``perfect`` as the check that the noisy pipeline at zero
    error is the perfect forecast (same metrics, another key).

    The forecasters know only what the house measured since the window's start (the run's
    own history): on its first day persistence has no yesterday and falls back to the
    clear-sky forecast (``forecast.persistence``), so a 1-day window says little of it.

    The other ``[forecast]`` values of the study's scenario (``--config``: bias, correlation
    time, cloud events) apply to every noisy run; the study sets only ``kind``,
    ``persistence``, ``pv_error_pct`` and ``seed``.

    Windows (``window``):

    * ``irma``: the scenario's own period on its own weather, by default the Irma week (the
      bundled Irma file, 2017-09-11, 7 days). With ``--config`` it is whatever period and
      weather that scenario names; the label stays ``irma``.
    * ``year``: 7-day windows from local midnight of every 56th day of the bundled year (1
      January, 26 February, 23 April, 18 June, 13 August, 8 October, 3 December: 7 windows,
      one every 8 weeks through the seasons, the last the year's worst for every size,
      ``resilience.window_starts``), on the year's weather (``resilience.year_weather``).
      The default grid is then 576 runs, about 50 min on 2 cores; ``--every-days 28``
      doubles the sample (14 windows, the last running into the data's padding,
      ``weather_padded``).

    Each weather is read once, put on the simulation step, digested into the keys of its
    tasks, and the two are scattered together to every worker (the Irma file is 8 days,
    small); a task picks its own. ``--quick``: the Irma week's first day only (1 day),
    ``perfect`` and ``noisy`` at 0 and 30 %, seed 0, each controller: 9 tasks with the
    default three, for CI and a first look.

Size: 24 forecaster configurations x 3 controllers x 15 windows = 1080 runs of 7 days,
about 100 min on 2 cores (the first 17 of them measured so); ``--every-days 84`` (6
windows, 432 runs) took 2106 s on 2 workers (REPRODUCTION.md).

Each task is keyed by ``resilience.task_key`` (the full scenario TOML, so its
``[forecast]`` kind, error and seed; the controller; the package version; the digest of
its weather) and runs through ``studies.engine``, as ``hems resilience`` does: its rows go
to the resumable Parquet dataset ``DIR/forecast_error.parquet`` as tasks complete (a study
killed and rerun computes only what is not on disk and ends with the same rows), a task
that raises is a row with status ``error``, a Dask cluster of ``--workers`` or an existing
``--scheduler``, interrupts end in one line.

The measured PV forecast error of a run (``pv_error_measured_pct``)
    The loop records, at every step, the PV the forecaster gave the controller for the step
    ending 24 h after that step's start (``forecast_pv_24h_wh``, before any repair). It is
    set against the true PV potential of that target step (``pv_potential_wh`` of the step
    143 rows later at a 10-min step), daylight target steps only (the clear-sky model's PV
    above zero there), and the error is ``100 * RMSE / RMS(truth)`` [%]: the definition of
    ``[forecast] pv_error_pct``, so the noisy forecaster's measured error estimates its
    nominal one and persistence and clear sky land on the same axis. The forecasts of a
    run's last day aim past its end; their targets are the exogenous series' look-ahead
    (``Exogenous.pv_wh`` past ``n_steps``: the same truth, which the run's
    ``pv_potential_wh`` records for its own steps), so a 1-day window has a day of pairs,
    not one. ``pv_error_bias_pct`` is the mean error over the mean truth [%],
    ``pv_error_samples`` the pairs used.

    How far a run's measured error is from the nominal: a day holds about 75 daylight
    pairs of an error correlated over hours (``[forecast] correlation_h``, 3 h) and
    lognormal (heavy-tailed), so few independent samples; a short window's measured error
    scatters widely and its median lies below the nominal (the mean of the squares is
    carried by rare large errors that a short window mostly misses). Measured with this
    function's definition on the noisy forecaster itself: nominal 30 %, 1-day Irma runs,
    seeds 0..19: 16 to 52 %, mean 27 %; 7-day Irma runs: 22 to 47 %, mean 29 %; 2-day
    windows from 1 March, 40 seeds: median 25 %, mean 29 %; 60-day windows, 10 seeds:
    27 to 34 %, mean 31 %. At 50 %: 2 days, median 38 %, mean 47 %; 60 days, mean 52 %.
    So the noisy runs are placed on the error axis at their nominal level (the error of
    the forecaster, which the measured one estimates), and persistence and clear sky, which
    have no nominal level, at their measured one (the mean over windows): on a week, as
    uncertain as a noisy run's.

Rows (one per task; ``DIR/forecast_error.parquet`` has every metric of ``run_metrics``,
``DIR/forecast_error.json`` the columns of :data:`JSON_COLUMNS`): ``forecaster,
error_pct, seed, window, window_start, window_end, days, controller``, the status fields
(``status, error_type, error, error_where, warnings, weather_padded``),
``fridge_violation_h_per_day, fridge_not_served_h_per_day, secondary_not_served_pct`` (the
paper's metrics), ``food_safe_usda, food_safe_cdc`` (the run's verdicts, ``food_safety``;
None where a run has none) and the measured error.

Summary (``forecast_error.json`` ``summary``), one entry per (window, forecaster,
error_pct, controller): runs, ok, errors, seeds and windows, and for every metric and the
measured error the mean, min and max over seeds and windows (runs that failed left out);
for the food verdicts the mean (the share of *all* the runs judged safe for good:
:func:`safe_verdicts`; a failed run, a run without a verdict and one "safe so far", its
spell still adding up at the end, count as not safe), min and max, and ``*_unknown``, the
runs without a verdict (failed, or none recorded: ``report.tables.food_verdict``).
``curves`` holds what the figures draw: per seed the mean over the windows, then the mean,
min and max over seeds (the spread over seeds), at x = the nominal error (noisy, perfect)
or the measured one (persistence, clear sky).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from resilient_hems.config import ConfigError, ForecastKind, ScenarioConfig, to_toml
from resilient_hems.exogenous import Exogenous, build_exogenous
from resilient_hems.results import write_json
from resilient_hems.sim.record import Col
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
from resilient_hems.studies.resilience import (
    PACKAGE_VERSION,
    load_weather,
    study_base,
    task_key,
    weather_sha256,
    window_layer,
    window_starts,
    year_weather,
)
from resilient_hems.studies.resilience_results import FOOD, safe_verdicts, unknown_verdicts
from resilient_hems.studies.scenario import Scenario, Sections, run_scenario, scenario_or_error
from resilient_hems.studies.store import study_row_types

STORE = "forecast_error.parquet"
RESULTS = "forecast_error.json"

NOISY_LEVELS: tuple[float, ...] = (0.0, 10.0, 20.0, 30.0, 50.0)
"""``[forecast] pv_error_pct`` of the noisy runs [%]."""

SEEDS: tuple[int, ...] = (0, 1, 2, 3, 4)
"""``[forecast] seed`` of the noisy runs with an error."""

YEAR_EVERY_DAYS = 56
"""Days between the starts of the year's windows [d] (module docstring: 7 windows)."""

LEAD_H = 24
"""Lead of the forecast whose error is measured [h] (``sim.record.FORECAST_LEADS_H``)."""

METRICS: tuple[str, ...] = (
    "fridge_violation_h_per_day",  # [h/day]
    "fridge_not_served_h_per_day",  # [h/day]
    "secondary_not_served_pct",  # [%]
)
"""The run metrics summarised (``metrics.run_metrics``)."""


MEASURED = "pv_error_measured_pct"

LABEL_TYPES: dict[str, pa.DataType] = study_row_types({
    "forecaster": pa.string(), "error_pct": pa.float64(), "seed": pa.int64(),
    "window": pa.string(), "window_start": pa.string(), "window_end": pa.string(),
    "days": pa.float64(), "controller": pa.string(), MEASURED: pa.float64(),
    "pv_error_bias_pct": pa.float64(), "pv_error_samples": pa.int64(),
})
"""The row's own columns, typed so that every part of the store agrees on them."""

JSON_COLUMNS: tuple[str, ...] = (
    "key", "forecaster", "error_pct", "seed", "window", "window_start", "window_end", "days",
    "controller", "status", "error_type", "error", "error_where", "warnings",
    "weather_padded", *METRICS, *FOOD, MEASURED, "pv_error_bias_pct", "pv_error_samples",
    "wall_s",
)
"""The columns of the rows in ``forecast_error.json`` (the Parquet store has them all)."""

WINDOWS: tuple[str, ...] = ("irma", "year")


@dataclass(frozen=True)
class Forecaster:
    """One forecaster configuration: ``kind`` (a ``[forecast] kind``), its nominal error
    ``error_pct`` [%] (noisy: ``pv_error_pct``; perfect: 0; persistence, clear sky: NaN,
    none) and ``seed`` (noisy: ``[forecast] seed``; 0 for the deterministic ones)."""

    kind: str
    error_pct: float = math.nan
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in {k.value for k in ForecastKind}:
            raise ValueError(f"unknown forecaster {self.kind!r}; choose from "
                             f"{', '.join(k.value for k in ForecastKind)}")
        # one NaN object for "none": NaN != NaN, and its hash is its identity, so that
        # equal configurations compare and hash equal
        error = float(self.error_pct)
        object.__setattr__(self, "error_pct", math.nan if math.isnan(error) else error)

    @property
    def name(self) -> str:
        """For a table: ``noisy 30 %``, ``persistence``, ..."""
        return f"noisy {self.error_pct:g} %" if self.kind == "noisy" else self.kind

    def section(self) -> dict[str, Any]:
        """What the task's ``[forecast]`` section gets (the rest stays as configured)."""
        if self.kind == "noisy":
            return {"kind": "noisy", "pv_error_pct": self.error_pct, "seed": self.seed}
        if self.kind == "persistence":
            return {"kind": "persistence", "persistence": "yesterday_scaled", "seed": 0}
        return {"kind": self.kind, "seed": 0}


def perfect() -> Forecaster:
    return Forecaster("perfect", 0.0)


def noisy(error_pct: float, seed: int = 0) -> Forecaster:
    return Forecaster("noisy", float(error_pct), seed)


def default_forecasters(levels: Sequence[float] = NOISY_LEVELS,
                        seeds: Sequence[int] = SEEDS) -> tuple[Forecaster, ...]:
    """``perfect``, ``persistence``, ``clearsky``, then ``noisy`` at every level with every
    seed (one, the first, at 0 %: the truth whatever the seed)."""
    return (perfect(), Forecaster("persistence"), Forecaster("clearsky"),
            *(noisy(level, seed) for level in levels
              for seed in (seeds if level > 0 else seeds[:1])))


QUICK_FORECASTERS = (perfect(), noisy(0.0), noisy(30.0))
"""The forecasters of ``--quick``."""


@dataclass(frozen=True)
class ForecastErrorSpec:
    """What the study covers: ``forecasters`` x ``controllers`` (variant names) x windows
    on ``base``'s scenario: its own period (``irma``; ``irma_days`` long [d], None: as the
    scenario says) and, unless ``year_every_days`` is None, ``year_days``-day windows [d]
    from every ``year_every_days``-th day of the year [d] (``year``)."""

    base: ScenarioConfig = field(default_factory=ScenarioConfig)
    forecasters: tuple[Forecaster, ...] = field(default_factory=default_forecasters)
    controllers: tuple[str, ...] = ("baseline", "mpc")
    irma_days: float | None = None
    year_every_days: int | None = YEAR_EVERY_DAYS
    year_days: float = 7.0

    def __post_init__(self) -> None:
        check_variants(self.controllers)
        if len(set(self.forecasters)) != len(self.forecasters) or not self.forecasters:
            raise ValueError("the forecaster configurations must be distinct (and some)")
        if (self.irma_days is not None and not self.irma_days > 0) or not self.year_days > 0:
            raise ValueError("window lengths must be > 0 days")
        if self.year_every_days is not None and self.year_every_days < 1:
            raise ValueError("year_every_days >= 1 is required")

    @classmethod
    def quick(cls, base: ScenarioConfig | None = None,
              controllers: tuple[str, ...] = ("baseline", "mpc")) -> ForecastErrorSpec:
        """``--quick``: the scenario's first day, perfect and noisy at 0 and 30 %, seed 0,
        no year windows."""
        return cls(base or ScenarioConfig(), QUICK_FORECASTERS, controllers, irma_days=1.0,
                   year_every_days=None)

    @property
    def levels(self) -> list[tuple[str, float]]:
        """The distinct (forecaster, error_pct) of the grid, in order."""
        return list(dict.fromkeys((f.kind, f.error_pct) for f in self.forecasters))


@dataclass(frozen=True)
class ForecastTask(VariantRunTask):
    """One run: a forecaster configuration with one controller on one window. ``scenario``
    is the scenario it runs, or None when it could not be built (``invalid`` says why)."""

    key: str
    forecaster: Forecaster
    controller: str
    window: str  # irma | year: also the name of its weather
    start: str  # ISO 8601 with UTC offset, first step
    end: str  # ISO 8601, the end of the last step
    days: float  # [d]
    scenario: Scenario | None
    invalid: str = ""

    def meta(self) -> dict[str, Any]:
        return {
            "key": self.key, "forecaster": self.forecaster.kind,
            "error_pct": float(self.forecaster.error_pct), "seed": int(self.forecaster.seed),
            "window": self.window, "window_start": self.start, "window_end": self.end,
            "days": float(self.days), "controller": self.controller,
            "package_version": PACKAGE_VERSION, **self.provenance(),
        }


@dataclass(frozen=True)
class ForecastErrorResult:
    """What ``forecast_error.json`` holds but its rows (``study``, ``summary``,
    ``curves``), the rows (one per task, in the grid's order), and how many tasks this
    invocation ran and found done on disk."""

    summary: dict[str, Any]
    rows: pd.DataFrame
    computed: int
    skipped: int


def study_windows(spec: ForecastErrorSpec, weathers: Mapping[str, pd.DataFrame]
                  ) -> list[tuple[str, list[tuple[str, Sections]], pd.Timestamp, float]]:
    """(window, its layers on ``spec.base``, start, days) of every window of the study,
    Irma first: a year window runs on the year's weather (``resilience.study_base``) unless
    the scenario names its own file."""
    irma = spec.base
    start = pd.Timestamp(irma.simulation.start)
    days = float(spec.irma_days or irma.simulation.days)
    windows = [("irma", [window_layer(start, days)], start, days)]
    if spec.year_every_days is not None:
        weather = year_weather(irma)
        windows += [("year", [*weather, window_layer(start, spec.year_days)], start,
                     float(spec.year_days))
                    for start in window_starts(weathers["year"], spec.year_every_days)]
    return windows


def window_titles(spec: ForecastErrorSpec, weathers: Mapping[str, pd.DataFrame]
                  ) -> dict[str, str]:
    """A figure panel's title for each kind of window of the study."""
    windows = study_windows(spec, weathers)
    _, _, start, days = windows[0]
    titles = {"irma": f"irma: {start:%Y-%m-%d}, {days:g} d"}
    year = windows[1:]
    if year:
        titles["year"] = (f"year: mean of {len(year)} windows of {spec.year_days:g} d, "
                          f"every {spec.year_every_days} d from {year[0][2]:%Y-%m-%d}")
    return titles


def load_weathers(spec: ForecastErrorSpec) -> dict[str, pd.DataFrame]:
    """The weather of each kind of window, on the simulation step (``resilience.
    load_weather``); one frame for both when the scenario names the year's file itself."""
    weathers = {"irma": load_weather(spec.base)}
    if spec.year_every_days is not None:
        year = study_base(spec.base)
        weathers["year"] = (weathers["irma"] if year.weather.path == spec.base.weather.path
                            else load_weather(year))
    return weathers


def make_tasks(spec: ForecastErrorSpec, weathers: Mapping[str, pd.DataFrame],
               digests: Mapping[str, str]) -> list[ForecastTask]:
    """Every (window, forecaster, controller) of the study, in that order; each scenario is
    ``spec.base`` with the controller, the window's layers and the forecaster's
    ``[forecast]`` values (``scenario.resolve_scenario``). A task whose layers do not make
    a valid scenario has ``scenario=None`` (an error, not run)."""
    tasks = []
    for window, layers, start, days in study_windows(spec, weathers):
        end = (start + pd.Timedelta(days=days)).isoformat()
        for forecaster in spec.forecasters:
            options = [*layers, (f"forecaster {forecaster.name}",
                                 {"forecast": forecaster.section()})]
            for controller in spec.controllers:
                scenario, invalid = scenario_or_error(spec.base, controller, options=options)
                toml = (to_toml(scenario.config) if scenario is not None else
                        repr((to_toml(spec.base), forecaster, start.isoformat(), days)))
                # the window's kind too: a --config naming the year's file and one of its
                # windows would otherwise give an Irma and a year task one key
                key = task_key(f"# window: {window}\n{toml}", controller, digests[window])
                tasks.append(ForecastTask(key, forecaster, controller, window,
                                          start.isoformat(), end, days, scenario, invalid))
    return tasks


def measured_pv_error(ts: pd.DataFrame, exo: Exogenous, step_s: int, lead_h: int = LEAD_H
                      ) -> dict[str, Any]:
    """The run's PV forecast error at ``lead_h`` (see the module's doc): the recorded
    forecast of each step for the step ending ``lead_h`` after its start, against the true
    PV there (the run's ``pv_potential_wh``, then the exogenous look-ahead past its end),
    daylight targets only (clear-sky model PV > 0): ``pv_error_measured_pct`` = 100 RMSE /
    RMS(truth), ``pv_error_bias_pct`` = 100 mean(error) / mean(truth) (NaN without daylight
    pairs), ``pv_error_samples`` the pairs."""
    n = len(ts)
    ahead = lead_h * 3600 // step_s - 1  # rows from a forecast's step to its target step
    truth_all = np.concatenate([ts[Col.PV_POTENTIAL_WH.value].to_numpy(dtype=float),
                                exo.pv_wh[n:]])
    forecast = ts[f"forecast_pv_{lead_h}h_wh"].to_numpy(dtype=float)
    target = np.arange(n) + ahead
    inside = target < min(len(truth_all), len(exo.pv_clearsky_model_wh))
    truth = np.full(n, np.nan)
    truth[inside] = truth_all[target[inside]]
    daylight = np.zeros(n, dtype=bool)
    daylight[inside] = exo.pv_clearsky_model_wh[target[inside]] > 0
    used = daylight & np.isfinite(forecast) & np.isfinite(truth)
    f, t = forecast[used], truth[used]
    rms = float(np.sqrt(np.mean(t * t))) if used.any() else 0.0
    return {
        MEASURED: 100.0 * float(np.sqrt(np.mean((f - t) ** 2))) / rms if rms > 0 else math.nan,
        "pv_error_bias_pct": 100.0 * float(f.sum() - t.sum()) / float(t.sum())
        if rms > 0 else math.nan,
        "pv_error_samples": int(used.sum()),
    }


def run_forecast_task(task: ForecastTask, weathers: Mapping[str, pd.DataFrame]
                      ) -> dict[str, Any]:
    """Run one task on its window's weather and return its row (``engine.task_row``): its
    labels, the run's flat metrics and its measured PV forecast error, or the error."""

    def compute() -> dict[str, Any]:
        if task.scenario is None:
            raise ConfigError(task.invalid)
        cfg = task.scenario.config
        exo = build_exogenous(cfg, weathers[task.window])
        result = run_scenario(task.scenario, exogenous=exo)
        return {**result.metrics,
                **measured_pv_error(result.timeseries, exo, cfg.simulation.step_s)}

    return task_row(task.meta(), compute)


def run_forecast_error(
    spec: ForecastErrorSpec,
    out: Path,
    engine: Engine | None = None,
    progress: Progress | None = None,
    *,
    notes: Notes | None = None,
) -> ForecastErrorResult:
    """Run (or finish) the study into ``out``: ``forecast_error.parquet`` (the store),
    ``forecast_error.json`` (study, summary, curves, rows) and the figures
    (``report.forecast_error_figures``). ``notes`` is told of damaged parts set aside.
    Raises OutputError for an ``out`` that cannot be a folder, ``SchedulerError`` for a
    scheduler that cannot be used (before anything is read), ``StudyInterrupted`` on a
    KeyboardInterrupt (``studies.engine``)."""
    t0 = time.perf_counter()
    runner = TaskRunner(out, STORE, run_forecast_task, engine, label="forecast-error",
                        column_types=LABEL_TYPES, notes=notes)

    def plan() -> Plan:
        weathers = load_weathers(spec)
        digests = {name: weather_sha256(w) for name, w in weathers.items()}
        return Plan(make_tasks(spec, weathers, digests), weathers, spec.base)

    with runner.interruptible():
        done = runner.run(plan, progress)
        tasks = done.plan.tasks
        rows = done.in_plan_order()
        summary = {
            "study": _study(spec, done.plan.shared, rows, len(tasks), done.computed,
                            time.perf_counter() - t0),
            "summary": summary_table(rows, spec),
            "curves": curves(rows, spec),
        }
        from resilient_hems.report.forecast_error_figures import forecast_error_figures

        summary["study"]["figures"] = [p.name for p in forecast_error_figures(
            out, summary["curves"], list(spec.controllers),
            window_titles(spec, done.plan.shared))]
        write_json(out / RESULTS, jsonable({**summary, "rows": json_rows(rows)}))
    return ForecastErrorResult(summary, rows, done.computed, done.skipped)


def _study(spec: ForecastErrorSpec, weathers: Mapping[str, pd.DataFrame], rows: pd.DataFrame,
           n_tasks: int, computed: int, wall_s: float) -> dict[str, Any]:
    windows = study_windows(spec, weathers)
    irma = spec.base
    return {
        "forecasters": [{"forecaster": f.kind, "error_pct": f.error_pct, "seed": f.seed}
                        for f in spec.forecasters],
        "controllers": list(spec.controllers),
        "windows": [{"window": w, "start": s.isoformat(), "days": d}
                    for w, _, s, d in windows],
        "weather": {"irma": irma.weather.path or "bundled Irma file",
                    **({"year": study_base(irma).weather.path}
                       if spec.year_every_days is not None else {})},
        "year_every_days": spec.year_every_days, "step_s": irma.simulation.step_s,
        "measured_error": f"RMSE of the {LEAD_H}-h-lead PV forecast over the RMS of the truth, "
                          "daylight target steps, in %",
        "tasks": n_tasks, "tasks_ok": int((rows["status"] == "ok").sum()),
        "tasks_error": int((rows["status"] != "ok").sum()),
        "computed_now": computed, "wall_s": wall_s, "package_version": PACKAGE_VERSION,
    }


def _level(rows: pd.DataFrame, forecaster: str, error_pct: float) -> pd.Series:
    """Rows of (forecaster, error_pct), NaN matching NaN."""
    err = rows["error_pct"].astype(float)
    same = err.isna() if math.isnan(error_pct) else (err == error_pct)
    return (rows["forecaster"] == forecaster) & same


def spread_stats(x: pd.Series) -> dict[str, float | None]:
    x = pd.to_numeric(x, errors="coerce").astype(float).dropna()
    if x.empty:
        return {"mean": None, "min": None, "max": None}
    return {"mean": float(x.mean()), "min": float(x.min()), "max": float(x.max())}


def _groups(rows: pd.DataFrame, spec: ForecastErrorSpec
            ) -> list[tuple[str, str, float, str, pd.DataFrame]]:
    out = []
    for window in WINDOWS:
        for kind, error_pct in spec.levels:
            for controller in spec.controllers:
                g = rows[(rows["window"] == window) & (rows["controller"] == controller)
                         & _level(rows, kind, error_pct)]
                if len(g):
                    out.append((window, kind, error_pct, controller, g))
    return out


def summary_table(rows: pd.DataFrame, spec: ForecastErrorSpec) -> list[dict[str, Any]]:
    """One entry per (window, forecaster, error_pct, controller) of the rows (see the
    module's doc): counts; mean, min and max of :data:`METRICS` and the measured error
    over the seeds and windows that ran; shares of the runs judged safe for good
    (``resilience_results.safe_verdicts``), and how many runs have no verdict."""
    table = []
    for window, kind, error_pct, controller, g in _groups(rows, spec):
        ok = g[g["status"] == "ok"]
        entry: dict[str, Any] = {
            "window": window, "forecaster": kind,
            "error_pct": None if math.isnan(error_pct) else error_pct,
            "controller": controller, "runs": len(g), "ok": len(ok), "errors": len(g) - len(ok),
            "seeds": int(g["seed"].nunique()), "windows": int(g["window_start"].nunique()),
        }
        table.append({**entry, **group_stats(g, (*METRICS, MEASURED))})
    return table


def group_stats(g: pd.DataFrame, metrics: Sequence[str]) -> dict[str, Any]:
    """A group of runs' summary: the mean, min and max of each of ``metrics`` over the
    runs that ran (``<metric>_mean``, ...), the same of the runs judged safe for good by
    each food rule (``resilience_results.safe_verdicts``, over every run) and how many have
    no verdict (``<rule>_unknown``)."""
    ok = g[g["status"] == "ok"]
    out: dict[str, Any] = {}
    for col in metrics:
        stats = spread_stats(ok[col]) if col in ok else spread_stats(pd.Series(dtype=float))
        out.update({f"{col}_{k}": v for k, v in stats.items()})
    for col in FOOD:
        out.update({f"{col}_{k}": v for k, v in spread_stats(safe_verdicts(g, col)).items()})
        out[f"{col}_unknown"] = unknown_verdicts(g, col)
    return out


def curves(rows: pd.DataFrame, spec: ForecastErrorSpec) -> list[dict[str, Any]]:
    """What the figures draw, one entry per (window, forecaster, error_pct, controller):
    for each metric (the food verdicts as shares of the runs judged safe) the mean over the
    windows of each seed, then the mean, min (``lo``) and max (``hi``) of those over the
    seeds; ``x``, the place on the error axis: the nominal error, or for a forecaster
    without one the mean measured error; ``measured``, the measured error alike."""
    out = []
    for window, kind, error_pct, controller, g in _groups(rows, spec):
        ok = g[g["status"] == "ok"]
        if ok.empty:
            continue
        seed = ok["seed"]
        metrics = {c: _seed_spread(ok[c].astype(float), seed) for c in METRICS}
        metrics.update({c: _seed_spread(safe_verdicts(g, c), g["seed"]) for c in FOOD})
        measured = _seed_spread(ok[MEASURED].astype(float), seed)
        x = error_pct if not math.isnan(error_pct) else measured["mean"]
        out.append({"window": window, "forecaster": kind,
                    "error_pct": None if math.isnan(error_pct) else error_pct,
                    "controller": controller, "seeds": int(ok["seed"].nunique()), "x": x,
                    "measured": measured, "metrics": metrics})
    return out


def _seed_spread(values: pd.Series, seed: pd.Series) -> dict[str, float | None]:
    """The mean of ``values`` over each seed's windows (NaN and missing left out), then
    the mean, min (``lo``) and max (``hi``) of those over the seeds."""
    per_seed = values.groupby(seed.loc[values.index]).mean().dropna()
    if per_seed.empty:
        return {"mean": None, "lo": None, "hi": None}
    return {"mean": float(per_seed.mean()), "lo": float(per_seed.min()),
            "hi": float(per_seed.max())}


def json_rows(rows: pd.DataFrame, columns: Sequence[str] = JSON_COLUMNS
              ) -> list[dict[str, Any]]:
    """The rows as a study's JSON has them: ``columns`` (default ``forecast_error.json``'s,
    :data:`JSON_COLUMNS`), None where a row has no value."""
    return [{c: plain(rec.get(c)) for c in columns} for rec in rows.to_dict(orient="records")]


def plain(v: Any) -> Any:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return None
    if v is pd.NA or v is pd.NaT:
        return None
    if isinstance(v, np.generic):
        return plain(v.item())
    return v


def jsonable(obj: Any) -> Any:
    """``obj`` with NaN as None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    return plain(obj)
