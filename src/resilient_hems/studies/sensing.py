"""Less sensing, measured: which sensor is worth buying (``hems study sensing``).

The paper's future work asks what the controllers lose with less information. This study
runs the Irma week (the scenario's own period and weather) with each *sensing
configuration* below, both controllers, and a few seeds, and tabulates the fridge's
violation, its hours not served, the food-safety verdicts and the secondary service, with
the estimator's error (its RMSE against the plant's true fridge temperature and battery
energy).

Every configuration runs on the same house: a family that opens the fridge door 20 times
a day (``[faults] door_openings_per_day = 20``, 5 kJ an opening: about 0.56 degC on the
paper's fridge), so that a configuration without a fridge thermometer meets a disturbance
its model does not know; a house whose fridge nobody opens would flatter it. The seeds
(``[faults] seed``) draw the door openings and the sensor faults; a row's metrics are the
mean over the seeds, with their min and max.

The configurations (:data:`SENSINGS`; the sections they set):

* ``exact``: every reading exact (the paper's setting, with the doors).
* ``noisy`` / ``noisy+kalman``: fridge reading noise 0.5 degC sd, battery 100 Wh sd; the
  readings as read (``[estimator] kind = "none"``) or Kalman-filtered.
* ``dropouts`` / ``dropouts+kalman``: 30 % of the readings missing.
* ``stale`` / ``stale+kalman``: a sensor freezes for an hour with 5 % probability a step.
* ``no_fridge_sensor``: no fridge thermometer: the model on the compressor's on/off history.
* ``no_battery_gauge``: coulomb counting from full, re-anchored when the battery is full,
  with exact flow meters; ``no_battery_gauge_drift``: meters 3 % optimistic both ways.
* ``no_sensors``: neither sensor, the meters drifting 3 %.
* ``step_15min`` / ``step_30min``: the controller every 15 or 30 min (exact readings; the
  horizon kept at 24 h). The compressor is on or off for a whole step: at 15 min one step
  on moves the paper's fridge by about 5.6 degC, more than its 4-degC band, so this asks
  what a coarser command costs, not only a slower sensor.

Each task is keyed as every study's (``resilience.task_key``: the full scenario, the
controller, the package version, the weather) and runs through ``studies.engine``: a
resumable Parquet store ``DIR/sensing.parquet``, Dask, interrupts in one line. Results:
``DIR/sensing.json`` (study, summary, rows) and ``DIR/sensing.md``, the table.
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

from resilient_hems.config import ConfigError, ScenarioConfig, to_toml
from resilient_hems.report.tables import share_cell, spread_cell
from resilient_hems.results import write_atomic, write_json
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
from resilient_hems.studies.forecast_error import (
    METRICS,
    group_stats,
    json_rows,
    jsonable,
)
from resilient_hems.studies.resilience import (
    PACKAGE_VERSION,
    load_weather,
    task_key,
    weather_sha256,
)
from resilient_hems.studies.resilience_results import FOOD
from resilient_hems.studies.scenario import Scenario, Sections, run_scenario, scenario_or_error
from resilient_hems.studies.store import study_row_types

STORE = "sensing.parquet"
RESULTS = "sensing.json"
TABLE = "sensing.md"

HOUSE: Mapping[str, Mapping[str, Any]] = {"faults": {"door_openings_per_day": 20.0}}
"""What every configuration shares: the family's door openings (module docstring)."""

NOISE = {"sensor_noise_c": 0.5, "sensor_noise_wh": 100.0}
KALMAN = {"kind": "kalman"}


@dataclass(frozen=True)
class Sensing:
    """A sensing configuration: its name, what it is, and the sections it sets (on top of
    :data:`HOUSE`)."""

    name: str
    description: str
    sections: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def layer(self) -> tuple[str, Sections]:
        """The configuration as a layer of a task's scenario (``scenario.resolve_scenario``):
        :data:`HOUSE` with the configuration's own sections over it."""
        merged = {s: {**HOUSE.get(s, {}), **self.sections.get(s, {})}
                  for s in {*HOUSE, *self.sections}}
        return f"sensing {self.name}", merged


SENSINGS: tuple[Sensing, ...] = (
    Sensing("exact", "every reading exact"),
    Sensing("noisy", "fridge 0.5 degC, battery 100 Wh noise; read as read",
            {"faults": NOISE}),
    Sensing("noisy+kalman", "the same noise, Kalman-filtered",
            {"faults": NOISE, "estimator": KALMAN}),
    Sensing("dropouts", "30 % of readings missing", {"faults": {"sensor_dropout_rate": 0.3}}),
    Sensing("dropouts+kalman", "30 % missing, Kalman filter",
            {"faults": {"sensor_dropout_rate": 0.3}, "estimator": KALMAN}),
    Sensing("stale", "a sensor freezes for 1 h, 5 % a step",
            {"faults": {"sensor_stale_rate": 0.05, "stale_steps": 6}}),
    Sensing("stale+kalman", "frozen sensors, Kalman filter",
            {"faults": {"sensor_stale_rate": 0.05, "stale_steps": 6}, "estimator": KALMAN}),
    Sensing("no_fridge_sensor", "no fridge thermometer: the model on the compressor's history",
            {"estimator": {"fridge_sensor": False}}),
    Sensing("no_battery_gauge", "coulomb counting from full, exact meters",
            {"estimator": {"battery_sensor": False}}),
    Sensing("no_battery_gauge_drift", "coulomb counting, meters 3 % optimistic",
            {"estimator": {"battery_sensor": False},
             "faults": {"flow_meter_error_pct": 3.0}}),
    Sensing("no_sensors", "neither sensor, meters 3 % optimistic",
            {"estimator": {"fridge_sensor": False, "battery_sensor": False},
             "faults": {"flow_meter_error_pct": 3.0}}),
    Sensing("step_15min", "the controller every 15 min",
            {"simulation": {"step_s": 900}, "controller": {"horizon_steps": 96}}),
    Sensing("step_30min", "the controller every 30 min",
            {"simulation": {"step_s": 1800}, "controller": {"horizon_steps": 48}}),
)
"""Every configuration of the study, in the table's order."""

QUICK = ("exact", "noisy", "noisy+kalman")
"""The configurations of ``--quick`` (1 day, 1 seed)."""

ESTIMATION = ("est_t_fr_rmse_c", "est_e_bat_rmse_wh")
"""The estimator's errors against the plant's truth [degC, Wh]."""

LABEL_TYPES: dict[str, pa.DataType] = study_row_types({
    "sensing": pa.string(), "seed": pa.int64(), "window_start": pa.string(),
    "days": pa.float64(), "controller": pa.string(), **{c: pa.float64() for c in ESTIMATION},
})

JSON_COLUMNS: tuple[str, ...] = (
    "key", "sensing", "seed", "window_start", "days", "controller", "status", "error_type",
    "error", "error_where", "warnings", *METRICS, *FOOD, *ESTIMATION, "wall_s",
)


@dataclass(frozen=True)
class SensingSpec:
    """``sensings`` x ``controllers`` x ``seeds`` on ``base``'s period (``days`` long [d];
    None: as the scenario says)."""

    base: ScenarioConfig = field(default_factory=ScenarioConfig)
    sensings: tuple[Sensing, ...] = SENSINGS
    controllers: tuple[str, ...] = ("baseline", "mpc")
    seeds: tuple[int, ...] = (0, 1, 2)
    days: float | None = None

    def __post_init__(self) -> None:
        check_variants(self.controllers)
        if not self.seeds or not self.sensings:
            raise ValueError("a study needs some seeds and some sensing configurations")

    @classmethod
    def quick(cls, base: ScenarioConfig | None = None,
              controllers: tuple[str, ...] = ("baseline", "mpc")) -> SensingSpec:
        """``--quick``: the scenario's first day, :data:`QUICK`, seed 0."""
        chosen = tuple(s for s in SENSINGS if s.name in QUICK)
        return cls(base or ScenarioConfig(), chosen, controllers, (0,), 1.0)


@dataclass(frozen=True)
class SensingTask(VariantRunTask):
    """One run: a sensing configuration with one controller and one seed."""

    key: str
    sensing: str
    controller: str
    seed: int
    start: str
    days: float
    scenario: Scenario | None
    invalid: str = ""

    def meta(self) -> dict[str, Any]:
        return {"key": self.key, "sensing": self.sensing, "seed": int(self.seed),
                "window_start": self.start, "days": float(self.days),
                "controller": self.controller, "package_version": PACKAGE_VERSION,
                **self.provenance()}


def make_tasks(spec: SensingSpec, digest: str) -> list[SensingTask]:
    """Every (configuration, seed, controller), in that order, each resolved by
    ``scenario.resolve_scenario``: ``spec.base``, the controller, the study's period and
    seed, the sensing configuration."""
    sim = spec.base.simulation
    days = float(spec.days or sim.days)
    tasks = []
    for sensing in spec.sensings:
        for seed in spec.seeds:
            options = [(f"days {days:g}, seed {seed}",
                        {"simulation": {"days": days}, "faults": {"seed": seed}}),
                       sensing.layer()]
            for controller in spec.controllers:
                scenario, invalid = scenario_or_error(spec.base, controller, options=options)
                toml = (to_toml(scenario.config) if scenario is not None else
                        repr((to_toml(spec.base), sensing, seed, days)))
                tasks.append(SensingTask(task_key(toml, controller, digest), sensing.name,
                                         controller, seed, sim.start.isoformat(), days,
                                         scenario, invalid))
    return tasks


def estimation_errors(ts: pd.DataFrame) -> dict[str, float]:
    """RMSE of the estimates the controller planned from against the plant's truth at the
    same instant (NaN estimates, a battery not seen, left out)."""
    out = {}
    for name, est, truth in (("est_t_fr_rmse_c", "est_t_fr_c", "t_fr_c"),
                             ("est_e_bat_rmse_wh", "est_e_bat_wh", "e_bat_wh")):
        err = (ts[est] - ts[truth]).to_numpy(dtype=float)
        err = err[np.isfinite(err)]
        out[name] = float(np.sqrt(np.mean(err * err))) if err.size else math.nan
    return out


def run_sensing_task(task: SensingTask, weather: pd.DataFrame) -> dict[str, Any]:
    """Run one task (``engine.task_row``): its labels, the run's metrics, the estimator's
    errors."""

    def compute() -> dict[str, Any]:
        if task.scenario is None:
            raise ConfigError(task.invalid)
        result = run_scenario(task.scenario, weather)
        return {**result.metrics, **estimation_errors(result.timeseries)}

    return task_row(task.meta(), compute)


@dataclass(frozen=True)
class SensingResult:
    summary: dict[str, Any]
    rows: pd.DataFrame
    computed: int
    skipped: int


def run_sensing(spec: SensingSpec, out: Path, engine: Engine | None = None,
                progress: Progress | None = None, *, notes: Notes | None = None
                ) -> SensingResult:
    """Run (or finish) the study into ``out``: the store, ``sensing.json`` and
    ``sensing.md``. Errors as ``studies.forecast_error.run_forecast_error``'s."""
    t0 = time.perf_counter()
    runner = TaskRunner(out, STORE, run_sensing_task, engine, label="sensing",
                        column_types=LABEL_TYPES, notes=notes)

    def plan() -> Plan:
        weather = load_weather(spec.base)
        return Plan(make_tasks(spec, weather_sha256(weather)), weather, spec.base)

    with runner.interruptible():
        done = runner.run(plan, progress)
        rows = done.in_plan_order()
        table = summary_table(rows, spec)
        summary = {"study": {
            "sensings": [{"sensing": s.name, "description": s.description,
                          "sections": {k: dict(v) for k, v in s.sections.items()}}
                         for s in spec.sensings],
            "house": {k: dict(v) for k, v in HOUSE.items()},
            "controllers": list(spec.controllers), "seeds": list(spec.seeds),
            "start": spec.base.simulation.start.isoformat(),
            "days": float(spec.days or spec.base.simulation.days),
            "tasks": len(done.plan.tasks), "tasks_ok": int((rows["status"] == "ok").sum()),
            "tasks_error": int((rows["status"] != "ok").sum()), "computed_now": done.computed,
            "wall_s": time.perf_counter() - t0, "package_version": PACKAGE_VERSION,
        }, "summary": table}
        write_json(out / RESULTS, jsonable({**summary, "rows": json_rows(rows, JSON_COLUMNS)}))
        write_atomic(out / TABLE, markdown_table(table, spec))
    return SensingResult(summary, rows, done.computed, done.skipped)


def summary_table(rows: pd.DataFrame, spec: SensingSpec) -> list[dict[str, Any]]:
    """One entry per (configuration, controller): counts, the mean, min and max over the
    seeds of :data:`METRICS` and :data:`ESTIMATION`, and the share of all its runs judged
    safe for good by each food rule (``forecast_error.group_stats``: unknown and "safe so
    far" count as not safe; ``*_unknown``: the runs without a verdict)."""
    out = []
    for sensing in spec.sensings:
        for controller in spec.controllers:
            g = rows[(rows["sensing"] == sensing.name) & (rows["controller"] == controller)]
            ok = g[g["status"] == "ok"]
            entry: dict[str, Any] = {"sensing": sensing.name, "controller": controller,
                                     "description": sensing.description, "runs": len(g),
                                     "ok": len(ok), "errors": len(g) - len(ok),
                                     **group_stats(g, (*METRICS, *ESTIMATION))}
            out.append(entry)
    return out


TABLE_COLUMNS = ("sensing", "controller", "fridge violation h/day", "fridge not served h/day",
                 "secondary not served %", "food safe USDA", "food safe CDC",
                 "fridge estimate RMSE degC", "battery estimate RMSE Wh")


def table_rows(table: Sequence[Mapping[str, Any]]) -> list[list[str]]:
    """The summary as text cells, :data:`TABLE_COLUMNS`: mean (min-max) over the seeds."""
    return [[e["sensing"], e["controller"],
             spread_cell(e, "fridge_violation_h_per_day", ".2f"),
             spread_cell(e, "fridge_not_served_h_per_day", ".2f"),
             spread_cell(e, "secondary_not_served_pct", ".1f"),
             share_cell(e, "food_safe_usda"), share_cell(e, "food_safe_cdc"),
             spread_cell(e, "est_t_fr_rmse_c", ".2f"), spread_cell(e, "est_e_bat_rmse_wh", ".0f")]
            for e in table]


def markdown_table(table: Sequence[Mapping[str, Any]], spec: SensingSpec) -> str:
    """``sensing.md``: the table, with what every configuration is."""
    head = "| " + " | ".join(TABLE_COLUMNS) + " |"
    lines = [head, "|" + "---|" * len(TABLE_COLUMNS)]
    lines += ["| " + " | ".join(cells) + " |" for cells in table_rows(table)]
    lines += ["", "Mean (min-max) over the seeds "
              f"{', '.join(map(str, spec.seeds))}; every configuration with "
              "20 door openings a day.", ""]
    lines += [f"- `{s.name}`: {s.description}" for s in spec.sensings]
    return "\n".join(lines) + "\n"
