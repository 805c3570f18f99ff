"""Will the food survive? Survival curves over outage starts and lengths (``hems survival``).

An outage starts every ``start_every_h`` hours of the weather's year (from local midnight of
1 January, the data's UTC offset) and runs ``max_days`` days, for a grid of PV + battery
sizes and controllers, on the task engine of ``hems resilience`` (``studies.engine``; one
task = one start x size x controller, its row in the Parquet dataset
``DIR/outages.parquet``). One run gives the whole survival curve of its start, because the
first ``d`` hours of a ``D``-day outage are a ``d``-hour outage (neither the plant nor the
controller knows when the grid returns). From each run's step records the row keeps, in
hours from the outage's start [h]:

* ``fridge_served_h``: the start of the first step in which the fridge needed power and got
  none (REopt's "resilience hours", with our criterion; ``metrics``' definition: the
  fridge needed power when its controller asked for it or it began the step above the band);
* ``food_safe_usda_h``, ``food_safe_cdc_h``: the longest outage the rule proves safe, the
  rule's failure time (``food_safety``: the end of the step at which it first fails) less
  one step, since any outage reaching the failure time holds the failing step;

each equal to ``run_h`` (the run's length, ``24 * max_days``) when nothing failed: the run is
censored there, and survives every outage of at most ``run_h``; but a rule whose spell (warm,
or without power) is still adding up at the run's end is "safe so far", unknown for an
outage of the run's whole length, and proves only ``run_h`` less one step (so the curve at
``24 * max_days`` is the year study's share, ``resilience_results.safe_verdicts``, and the
curve stays monotone; before the end, a spell under way at ``d`` that had not failed the
rule by ``d`` counts as surviving ``d``, the issue's definition). An outage of length ``d`` is
survived when the time is at least ``d``. The verdicts err towards "not survived": a task
that failed (status ``error``), or a time that cannot be read from its run (NaN), survives
no outage at all (time 0 in :func:`survival_curve` and the resilience hours).

From the rows (never stored per duration) come ``DIR/survival.json``'s curves, for
``duration_h = 1 .. 24 * max_days``: the share of starts surviving each duration, per size
and controller; REopt's resilience hours (min, mean, max over the starts); the mean
resilience hours by start month and start hour; and, with a target
(``"p_food_safe_usda@72h>=0.95"``, :func:`parse_survival_target`), the cheapest size meeting
it (``resilience_results.cheapest_answer``). Figures: ``report.survival_figures``.

What the year study shares is imported from ``studies.resilience``: the base scenario on the
bundled year, the weather read once, its digest, the task key, the window as a scenario
layer; an outage starting at local midnight is the same scenario (the same key) as the
year study's window of that day and length.
"""

from __future__ import annotations

import difflib
import json
import math
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
from numpy.typing import ArrayLike

from resilient_hems.config import ConfigError, ScenarioConfig, to_toml
from resilient_hems.metrics import fridge_needs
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
from resilient_hems.studies.resilience import (
    PACKAGE_VERSION,
    load_weather,
    study_base,
    task_key,
    weather_sha256,
    window_layer,
)
from resilient_hems.studies.resilience_results import (
    NUMBER,
    Target,
    TargetError,
    cheapest_answer,
    parse_comparison,
)
from resilient_hems.studies.resilience_results import TARGET_METRICS as YEAR_METRICS
from resilient_hems.studies.scenario import (
    Scenario,
    extended_or_error,
    run_scenario,
    scenario_or_error,
    shared_exogenous,
)
from resilient_hems.studies.store import read_rows, study_row_types
from resilient_hems.systems import PAPER_SIZES, System

STORE = "outages.parquet"
"""The study's dataset in its results folder: one row per task."""
RESULTS = "survival.json"
"""The study's summary in its results folder."""

TIME_COLUMNS: tuple[str, ...] = ("fridge_served_h", "food_safe_usda_h", "food_safe_cdc_h")
"""A row's survival times [h]: an outage of length d is survived when the time is >= d."""

CURVES: dict[str, str] = {
    "p_fridge_served": "fridge_served_h",
    "p_food_safe_usda": "food_safe_usda_h",
    "p_food_safe_cdc": "food_safe_cdc_h",
}
"""Each curve of ``survival.json`` [-] and the row's time it is read from."""

OUTAGE_COLUMN_TYPES: dict[str, pa.DataType] = study_row_types({
    "size": pa.string(), "panels": pa.int64(), "strings": pa.int64(),
    "cost_usd": pa.float64(), "controller": pa.string(), "start": pa.string(),
    "end": pa.string(), "month": pa.int64(), "start_hour": pa.int64(),
    "days": pa.float64(),
    **dict.fromkeys(("run_h", *TIME_COLUMNS, "food_unsafe_after_usda_h",
                     "food_unsafe_after_cdc_h"), pa.float64()),
    "fridge_first_not_served": pa.string(),
})
"""An outage row's own columns, typed so that every part agrees on them (``store``): the
study's labels, the columns of every study's row, and the survival times (a part of failed
tasks has none of them); the run's metrics follow with the types of their values."""

_EPS_H = 1e-9  # times are whole steps in hours, durations whole hours: exact but for rounding


# -- the study's tasks --------------------------------------------------------------------------


@dataclass(frozen=True)
class SurvivalSpec:
    """What a survival study covers: outages starting every ``start_every_h`` hours [h] of
    the year (only the first ``max_starts`` of them, if given), each run for ``max_days``
    days [d], for ``sizes`` x ``controllers`` (variant names) on ``base``'s scenario.
    ``24 * max_days`` must be a whole number of hours (the curves' last duration), and the
    starts must fall on the simulation's steps."""

    base: ScenarioConfig = field(default_factory=ScenarioConfig)
    sizes: tuple[System, ...] = tuple(PAPER_SIZES.values())
    controllers: tuple[str, ...] = ("baseline", "mpc")
    max_days: float = 7.0
    start_every_h: int = 24
    max_starts: int | None = None

    def __post_init__(self) -> None:
        check_variants(self.controllers)
        names = [s.name for s in self.sizes]
        if len(set(names)) != len(names) or not names:
            raise ValueError(f"sizes need distinct names, got {names}")
        if self.start_every_h < 1:
            raise ValueError(f"start_every_h must be >= 1 h, got {self.start_every_h}")
        if self.max_starts is not None and self.max_starts < 1:
            raise ValueError(f"max_starts must be >= 1, got {self.max_starts}")
        hours = 24.0 * self.max_days
        if not (math.isfinite(hours) and hours >= 1 and abs(hours - round(hours)) < 1e-9):
            raise ValueError(f"max_days = {self.max_days:g} d is not a whole number of hours "
                             "(at least 1 h)")
        step_s = self.base.simulation.step_s
        if (self.start_every_h * 3600) % step_s:
            raise ValueError(f"start_every_h = {self.start_every_h} h is not a whole number of "
                             f"the simulation's {step_s}-s steps")

    @property
    def max_h(self) -> int:
        """The longest outage of the curves, ``24 * max_days`` [h]."""
        return round(24.0 * self.max_days)

    @property
    def durations_h(self) -> np.ndarray:
        """The curves' durations, 1 .. ``max_h`` [h]."""
        return np.arange(1, self.max_h + 1, dtype=float)


@dataclass(frozen=True)
class OutageTask(VariantRunTask):
    """One outage start of one size with one controller, ``days`` days [d] long.
    ``scenario`` is what the task runs, or None when its layers did not make a valid
    scenario (``invalid`` says why)."""

    key: str
    size: System
    controller: str
    start: str  # ISO 8601 with UTC offset, the outage's first step
    end: str  # ISO 8601, the end of the run's last step
    days: float  # [d]
    scenario: Scenario | None
    invalid: str = ""

    def meta(self) -> dict[str, Any]:
        start = pd.Timestamp(self.start)
        return {
            "key": self.key, "size": self.size.name, "panels": self.size.panels,
            "strings": self.size.strings, "cost_usd": float(self.size.cost_usd),
            "controller": self.controller, "start": self.start, "end": self.end,
            "month": int(start.month), "start_hour": int(start.hour),
            "days": float(self.days), "package_version": PACKAGE_VERSION,
            **self.provenance(),
        }


@dataclass(frozen=True)
class SurvivalResult:
    """The study's summary (as written to survival.json), its rows (one per task of this
    study, in the plan's order), and how many tasks this invocation ran and found done."""

    summary: dict[str, Any]
    rows: pd.DataFrame
    computed: int
    skipped: int


def outage_starts(weather: pd.DataFrame, every_h: int,
                  max_starts: int | None = None) -> pd.DatetimeIndex:
    """Every ``every_h``-th hour [h] of the year of the weather's first row, from local
    midnight (the data's UTC offset) of 1 January to the year's last hour; the first
    ``max_starts`` of them if given. With ``every_h = 24 k`` these are
    ``resilience.window_starts(weather, k)``, the year study's windows."""
    year = weather.index[0].year
    starts = pd.date_range(pd.Timestamp(year=year, month=1, day=1),
                           pd.Timestamp(year=year, month=12, day=31, hour=23),
                           freq=f"{every_h}h", tz=weather.index.tz)
    return starts if max_starts is None else starts[:max_starts]


def make_tasks(spec: SurvivalSpec, base: ScenarioConfig, weather: pd.DataFrame,
               weather_digest: str) -> list[OutageTask]:
    """Every (size, start, controller) of the study, in that order, each resolved as
    ``scenario.resolve_scenario`` would (``base``, the size, the controller, the outage as
    the year study's window layer; the layers below the window once per size and
    controller, ``scenario.extend_scenario``), keyed as the year study keys its windows
    (``resilience.task_key``). A task whose layers do not make a valid scenario has
    ``scenario=None`` (recorded as an error, not run)."""
    tasks = []
    span = pd.Timedelta(days=spec.max_days)
    for size in spec.sizes:
        sized = {c: scenario_or_error(base, c, system=size) for c in spec.controllers}
        for start in outage_starts(weather, spec.start_every_h, spec.max_starts):
            outage = window_layer(start, spec.max_days)
            for controller in spec.controllers:
                scenario, invalid = extended_or_error(*sized[controller], [outage])
                toml = to_toml(scenario.config) if scenario is not None else json.dumps(
                    {"base": to_toml(base), "size": repr(size), "start": start.isoformat(),
                     "days": spec.max_days})
                tasks.append(OutageTask(task_key(toml, controller, weather_digest), size,
                                        controller, start.isoformat(),
                                        (start + span).isoformat(), spec.max_days, scenario,
                                        invalid))
    return tasks


# -- one run's survival times --------------------------------------------------------------------


def _rule_times(metrics: dict[str, Any], rule: str, start: pd.Timestamp, step_s: float,
                run_h: float) -> tuple[float, float]:
    """(the longest outage rule ``rule`` proves safe, its failure time) [h] from the start;
    (run_h, NaN) when it never failed, (run_h less one step, NaN) when it never failed but
    its spell was still adding up at the run's end ("safe so far": unknown after the whole
    run, as in every study, ``resilience_results.safe_verdicts``), (NaN, NaN) when the
    metrics do not say."""
    safe, since = metrics.get(f"food_safe_{rule}"), metrics.get(f"food_unsafe_since_{rule}")
    if safe is True and since is None:
        if metrics.get(f"food_{rule}_open_at_end") is False:
            return run_h, math.nan
        return max(0.0, run_h - step_s / 3600.0), math.nan
    if safe is False and isinstance(since, str):
        fail_h = (pd.Timestamp(since) - start).total_seconds() / 3600.0
        if math.isfinite(fail_h) and fail_h >= 0:
            return max(0.0, fail_h - step_s / 3600.0), fail_h
    return math.nan, math.nan


def survival_times(ts: pd.DataFrame, metrics: dict[str, Any], step_s: float,
                   t_high_c: float) -> dict[str, Any]:
    """The survival columns of one run's row (module docstring), from its step records
    ``ts`` (indexed by step start) and its metrics (``metrics.run_metrics``: the food-safety
    verdicts and failure times): ``run_h`` [h], ``fridge_served_h`` [h],
    ``fridge_first_not_served`` (ISO 8601, None: never), ``food_safe_usda_h``,
    ``food_safe_cdc_h`` [h] and ``food_unsafe_after_usda_h``, ``food_unsafe_after_cdc_h``
    (the failure times [h]; NaN: never failed). ``step_s`` [s], ``t_high_c`` [°C]."""
    run_h = len(ts) * step_s / 3600.0
    if len(ts) == 0:
        return {"run_h": 0.0, **dict.fromkeys(TIME_COLUMNS, math.nan),
                "fridge_first_not_served": None, "food_unsafe_after_usda_h": math.nan,
                "food_unsafe_after_cdc_h": math.nan}
    start = pd.Timestamp(ts.index[0])
    missed = np.flatnonzero(fridge_needs(ts, t_high_c)[1])
    out: dict[str, Any] = {"run_h": run_h}
    if missed.size:
        first = pd.Timestamp(ts.index[missed[0]])
        out["fridge_served_h"] = (first - start).total_seconds() / 3600.0
        out["fridge_first_not_served"] = first.isoformat()
    else:
        out["fridge_served_h"], out["fridge_first_not_served"] = run_h, None
    for rule in ("usda", "cdc"):
        out[f"food_safe_{rule}_h"], out[f"food_unsafe_after_{rule}_h"] = _rule_times(
            metrics, rule, start, step_s, run_h)
    return out


def run_outage(task: OutageTask, weather: pd.DataFrame) -> dict[str, Any]:
    """Run one task and return its row (``engine.task_row``): the task's labels, status
    ``ok``, the run's flat metrics (``run_scenario``, on the inputs this process shares
    between the windows of ``weather``, ``scenario.shared_exogenous``) and its survival
    times (:func:`survival_times`), or status ``error`` with the exception; never raises."""

    def compute() -> dict[str, Any]:
        if task.scenario is None:
            raise ConfigError(task.invalid)
        cfg = task.scenario.config
        run = run_scenario(task.scenario, weather,
                           exogenous=shared_exogenous(cfg, weather))
        return {**run.metrics, **survival_times(run.timeseries, run.metrics,
                                                cfg.simulation.step_s, cfg.fridge.t_high_c)}

    return task_row(task.meta(), compute)


# -- from the rows: curves, resilience hours, the heat map -----------------------------------------


def proven_times(rows: pd.DataFrame, column: str) -> np.ndarray:
    """``rows``' ``column`` [h] as the time each start proves it survives: 0 for a task that
    failed or a time that is unknown (NaN, or no such column)."""
    if column not in rows:
        return np.zeros(len(rows))
    t = pd.to_numeric(rows[column], errors="coerce").to_numpy(dtype=float)
    ok = (rows["status"] == "ok").to_numpy() if "status" in rows else np.ones(len(rows), bool)
    return np.where(ok & np.isfinite(t), t, 0.0)


def survival_curve(times_h: ArrayLike, durations_h: ArrayLike) -> np.ndarray:
    """The share of starts surviving each duration [-]: ``mean(times_h >= d)`` for each
    ``d`` of ``durations_h`` [h]; a NaN time survives nothing. Never increases with the
    duration; NaN for every duration when there is no start."""
    t = np.asarray(times_h, dtype=float).ravel()
    d = np.asarray(durations_h, dtype=float).ravel()
    if t.size == 0:
        return np.full(d.shape, math.nan)
    t = np.where(np.isnan(t), -math.inf, t)
    return (t[None, :] >= d[:, None] - _EPS_H).mean(axis=1)


def resilience_hours(times_h: ArrayLike) -> dict[str, float | None]:
    """REopt's resilience hours over the starts [h]: min, mean and max of the time to the
    first fridge step not served (censored at the run's length; NaN counts as 0)."""
    t = np.asarray(times_h, dtype=float).ravel()
    if t.size == 0:
        return {"resilience_h_min": None, "resilience_h_mean": None, "resilience_h_max": None}
    t = np.where(np.isfinite(t), t, 0.0)
    return {"resilience_h_min": float(t.min()), "resilience_h_mean": float(t.mean()),
            "resilience_h_max": float(t.max())}


def _size_labels(size: System) -> dict[str, Any]:
    return {"size": size.name, "panels": size.panels, "strings": size.strings,
            "cost_usd": float(size.cost_usd)}


def _none_if_nan(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


def curve_rows(rows: pd.DataFrame, sizes: Sequence[System], controllers: Sequence[str],
               durations_h: ArrayLike) -> list[dict[str, Any]]:
    """One entry per size, controller and duration (in that order), from the study's rows:
    ``size, panels, strings, cost_usd, controller, duration_h`` [h], the shares
    ``p_fridge_served, p_food_safe_usda, p_food_safe_cdc`` [-] (None: no start) and
    ``n_starts`` (every start of the group, failed ones included, as not surviving)."""
    d = np.asarray(durations_h, dtype=float)
    out = []
    for size in sizes:
        for controller in controllers:
            g = _group(rows, size.name, controller)
            curves = {p: survival_curve(proven_times(g, col), d) for p, col in CURVES.items()}
            for i, duration in enumerate(d):
                out.append({**_size_labels(size), "controller": controller,
                            "duration_h": int(duration) if duration.is_integer() else duration,
                            **{p: _none_if_nan(c[i]) for p, c in curves.items()},
                            "n_starts": len(g)})
    return out


def _group(rows: pd.DataFrame, size: str, controller: str) -> pd.DataFrame:
    if rows.empty:
        return rows
    return rows[(rows["size"] == size) & (rows["controller"] == controller)]


def resilience_table(rows: pd.DataFrame, sizes: Sequence[System],
                     controllers: Sequence[str]) -> list[dict[str, Any]]:
    """One entry per size and controller: the starts (``n_starts``; ``errors``: tasks that
    failed; ``unknown``: runs whose fridge time could not be read; ``served_throughout``:
    runs censored, the fridge served to their end) and the resilience hours [h]
    (:func:`resilience_hours`, a failed or unknown start counting 0)."""
    out = []
    for size in sizes:
        for controller in controllers:
            g = _group(rows, size.name, controller)
            ok = (g["status"] == "ok").to_numpy() if len(g) else np.zeros(0, bool)
            raw = (pd.to_numeric(g["fridge_served_h"], errors="coerce").to_numpy(dtype=float)
                   if "fridge_served_h" in g else np.full(len(g), math.nan))
            run_h = (pd.to_numeric(g["run_h"], errors="coerce").to_numpy(dtype=float)
                     if "run_h" in g else np.full(len(g), math.nan))
            out.append({
                **_size_labels(size), "controller": controller, "n_starts": len(g),
                "errors": int((~ok).sum()), "unknown": int((ok & ~np.isfinite(raw)).sum()),
                "served_throughout": int((ok & np.isfinite(raw) & (raw >= run_h - _EPS_H)).sum()),
                **resilience_hours(proven_times(g, "fridge_served_h")),
            })
    return out


def dominates(larger: System, smaller: System) -> bool:
    """Whether ``larger`` has at least the PV and the storage of ``smaller`` (panels and
    strings of the same parts), and more of one."""
    return (larger.panels >= smaller.panels and larger.strings >= smaller.strings
            and (larger.panels, larger.strings) != (smaller.panels, smaller.strings))


def size_order(rows: pd.DataFrame, sizes: Sequence[System], controllers: Sequence[str]
               ) -> list[dict[str, Any]]:
    """Where more PV or storage survived less, on the same controller and start: one entry
    per controller, pair of sizes of which the ``larger`` dominates the ``smaller``
    (:func:`dominates`) and survival time (:data:`CURVES`' columns): ``starts`` compared
    (both runs ok), ``starts_worse`` (the larger's time shorter), and for the worst of them
    its ``worst_start`` and ``worst_shortfall_h`` (how much shorter [h]; None when no start
    is worse). A larger system can survive less: the controller spends what it expects to
    have (more secondary service on more PV, for instance), so these are to be explained,
    not asserted away (REPRODUCTION.md)."""
    out = []
    for controller in controllers:
        for small in sizes:
            for large in sizes:
                if not dominates(large, small):
                    continue
                a, b = (_group(rows, s.name, controller) for s in (small, large))
                a, b = (g[g["status"] == "ok"].set_index("start") for g in (a, b))
                both = a.index.intersection(b.index)
                for column in CURVES.values():
                    gap = (pd.to_numeric(a.loc[both, column], errors="coerce")
                           - pd.to_numeric(b.loc[both, column], errors="coerce"))
                    worse = gap[gap > _EPS_H]
                    out.append({
                        "controller": controller, "smaller": small.name, "larger": large.name,
                        "time": column, "starts": len(both), "starts_worse": len(worse),
                        "worst_start": str(worse.idxmax()) if len(worse) else None,
                        "worst_shortfall_h": float(worse.max()) if len(worse) else None,
                    })
    return out


def month_hour_table(rows: pd.DataFrame, sizes: Sequence[System],
                     controllers: Sequence[str]) -> list[dict[str, Any]]:
    """The heat map's cells: per size, controller, start month (1-12) and start hour (0-23,
    local), the mean resilience hours [h] over those starts (a failed or unknown start
    counting 0) and their number; only cells with a start."""
    out = []
    for size in sizes:
        for controller in controllers:
            g = _group(rows, size.name, controller)
            if g.empty:
                continue
            frame = pd.DataFrame({"month": g["month"].to_numpy(dtype=int),
                                  "hour": g["start_hour"].to_numpy(dtype=int),
                                  "t": proven_times(g, "fridge_served_h")})
            for (month, hour), cell in frame.groupby(["month", "hour"], sort=True):
                out.append({"size": size.name, "controller": controller, "month": int(month),
                            "start_hour": int(hour),
                            "resilience_h_mean": float(cell["t"].mean()),
                            "n_starts": len(cell)})
    return out


# -- targets ---------------------------------------------------------------------------------------


TARGET_METRICS: dict[str, str] = {
    "p_fridge_served": "share of starts with the fridge served throughout the outage",
    "p_food_safe_usda": "share of starts with the food safe by the USDA rule",
    "p_food_safe_cdc": "share of starts with the food safe by the CDC rule",
}
"""The curves a target may compare [-]."""

_EXAMPLE = "write METRIC@DURATION OP SHARE, e.g. p_food_safe_usda@72h>=0.95"
_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_DURATION_RE = re.compile(rf"({NUMBER})\s*([A-Za-z]*)")
_UNITS_H = {"h": 1.0, "d": 24.0}


@dataclass(frozen=True)
class SurvivalTarget:
    """``metric@duration_h op value``: e.g. p_food_safe_usda at 72 h >= 0.95 (a share
    [-] of the starts surviving an outage of ``duration_h`` [h])."""

    metric: str
    duration_h: int
    op: str
    value: float

    @property
    def column(self) -> str:
        """The name of the share in the cheapest-size table: ``p_food_safe_usda@72h``."""
        return f"{self.metric}@{self.duration_h}h"

    def as_target(self) -> Target:
        """The same comparison as the year study's target (``resilience_results``) on
        :attr:`column`, for its ``cheapest`` and ``cheapest_answer``."""
        return Target(self.column, self.op, self.value)

    def holds(self, x: float) -> bool:
        return self.as_target().holds(x)

    def __str__(self) -> str:
        return str(self.as_target())


def parse_survival_target(text: str, max_h: float | None = None) -> SurvivalTarget:
    """Read a target such as ``"p_food_safe_usda@72h>=0.95"`` or ``"p_fridge_served @ 3d >
    0.5"``: a metric of :data:`TARGET_METRICS`, ``@`` and a whole number of hours written in
    h or d, one of ``>= > <= <``, and a share in [0, 1] (spaces between the parts allowed).
    Never evaluated: read part by part. ``max_h`` [h], the study's longest outage, bounds
    the duration.

    Raises :class:`resilience_results.TargetError` naming what is wrong: an unknown metric
    (with the closest one and all of them), a missing ``@`` or duration, a duration without
    a unit or with another, one that is not a whole number of hours, not positive or longer
    than ``max_h``, a missing or unknown comparison, a missing or malformed number, a
    number outside [0, 1], text after the number."""
    s = text.strip()
    if not s:
        raise TargetError(f"the target is empty; {_EXAMPLE}")
    name = _NAME_RE.match(s)
    if name is None:
        raise TargetError(f"target {text!r} does not start with a metric name; {_EXAMPLE}")
    metric = name.group()
    if metric not in TARGET_METRICS:
        close = difflib.get_close_matches(metric, TARGET_METRICS, n=1)
        hint = f" (did you mean {close[0]}?)" if close else (
            " (a share of hems resilience's weekly windows)" if metric in YEAR_METRICS else "")
        raise TargetError(f"target {text!r}: unknown metric {metric!r}{hint}; choose one of "
                          f"{', '.join(TARGET_METRICS)}")
    rest = s[name.end():].lstrip()
    if not rest.startswith("@"):
        raise TargetError(f"target {text!r}: expected @DURATION after {metric} (e.g. "
                          f"{metric}@72h or {metric}@3d); {_EXAMPLE}")
    rest = rest[1:].lstrip()
    dur = _DURATION_RE.match(rest)
    if dur is None:
        raise TargetError(f"target {text!r}: expected a duration after @, a number with the "
                          "unit h or d (e.g. 72h, 3d)")
    number, unit = dur.group(1), dur.group(2)
    if not unit:
        raise TargetError(f"target {text!r}: the duration {number} needs a unit, h or d "
                          f"(e.g. {number}h)")
    if unit not in _UNITS_H:
        raise TargetError(f"target {text!r}: {unit!r} is not a unit of the duration; use h "
                          "(hours) or d (days)")
    hours = float(number) * _UNITS_H[unit]
    if not hours >= 1:
        raise TargetError(f"target {text!r}: the duration {number}{unit} is shorter than 1 h")
    if abs(hours - round(hours)) > 1e-9:
        raise TargetError(f"target {text!r}: the duration {number}{unit} is {hours:g} h; the "
                          "curves are on whole hours")
    if max_h is not None and hours > max_h + 1e-9:
        in_h = "" if unit == "h" else f" ({hours:g} h)"
        raise TargetError(f"target {text!r}: the duration {number}{unit}{in_h} is longer "
                          f"than the study's outages ({max_h:g} h, --max-days {max_h / 24:g})")
    op, value = parse_comparison(text, rest[dur.end():], f"{metric}@{number}{unit}", metric,
                                 _EXAMPLE)
    return SurvivalTarget(metric, round(hours), op, value)


def target_table(curves: Sequence[dict[str, Any]], resilience: Sequence[dict[str, Any]],
                 target: SurvivalTarget) -> list[dict[str, Any]]:
    """The year study's cheapest-size table (``resilience_results.cheapest``) for
    ``target``: per size and controller its cost [USD], its failed tasks (``errors``: such
    a size is never chosen) and the share at the target's duration [-]."""
    at = {(c["size"], c["controller"]): c[target.metric] for c in curves
          if c["duration_h"] == target.duration_h}
    return [{"size": e["size"], "cost_usd": e["cost_usd"], "controller": e["controller"],
             "errors": e["errors"], target.column: at.get((e["size"], e["controller"]))}
            for e in resilience]


# -- the study ---------------------------------------------------------------------------------


def read_outages(folder: Path) -> pd.DataFrame:
    """The rows of an ``outages.parquet`` dataset (``store.read_rows``; empty: the outage
    rows' columns)."""
    return read_rows(folder, OUTAGE_COLUMN_TYPES)


def run_survival(
    spec: SurvivalSpec,
    out: Path,
    engine: Engine | None = None,
    progress: Progress | None = None,
    *,
    weather: pd.DataFrame | None = None,
    target: SurvivalTarget | None = None,
    target_controller: str = "mpc",
    notes: Notes | None = None,
    figures: bool = True,
) -> SurvivalResult:
    """Run (or finish) the study into ``out``: ``outages.parquet``, ``survival.json`` (the
    curves, the resilience hours, the month x start-hour table and, with ``target``, the
    cheapest sizes for ``target_controller`` and the others) and, with ``figures``, the
    figures (``report.survival_figures``). ``weather`` replaces the scenario's (already on
    the simulation step); ``notes`` is told of damaged parts set aside. Raises OutputError
    for an ``out`` that cannot be a folder, ``SchedulerError`` for a scheduler that cannot
    be used, ``StudyInterrupted`` on a KeyboardInterrupt (``studies.engine``)."""
    t0 = time.perf_counter()
    runner = TaskRunner(out, STORE, run_outage, engine, label="survival",
                        column_types=OUTAGE_COLUMN_TYPES, notes=notes)
    base = study_base(spec.base)

    def plan() -> Plan:
        year = load_weather(base) if weather is None else weather
        return Plan(make_tasks(spec, base, year, weather_sha256(year)), year, base)

    with runner.interruptible():
        done = runner.run(plan, progress)
        rows = done.in_plan_order()
        summary = summarise(spec, base, rows, done.plan.shared, len(done.plan.tasks),
                            done.computed, time.perf_counter() - t0)
        if target is not None:
            summary["cheapest"] = cheapest_answer(
                target_table(summary["curves"], summary["resilience"], target),
                target.as_target(), target_controller, spec.controllers)
        if figures:
            from resilient_hems.report.survival_figures import FIGURES, survival_figures

            summary["study"]["figures"] = list(FIGURES)
        write_json(out / RESULTS, summary)
        if figures:
            survival_figures(out, summary)
    return SurvivalResult(summary, rows, done.computed, done.skipped)


def summarise(spec: SurvivalSpec, base: ScenarioConfig, rows: pd.DataFrame,
              weather: pd.DataFrame, n_tasks: int, computed: int, wall_s: float
              ) -> dict[str, Any]:
    """``survival.json``: ``study`` (what ran), ``curves`` (:func:`curve_rows`),
    ``resilience`` (:func:`resilience_table`), ``by_month_hour``
    (:func:`month_hour_table`) and ``size_order`` (:func:`size_order`)."""
    starts = outage_starts(weather, spec.start_every_h, spec.max_starts)
    status = rows["status"] if "status" in rows else pd.Series(dtype=object)
    return {
        "study": {
            "max_days": spec.max_days, "max_h": spec.max_h,
            "start_every_h": spec.start_every_h, "starts": len(starts),
            "first_start": starts[0].isoformat(), "last_start": starts[-1].isoformat(),
            "controllers": list(spec.controllers),
            "sizes": [_size_labels(s) for s in spec.sizes],
            "weather": base.weather.path, "step_s": base.simulation.step_s,
            "tasks": n_tasks, "tasks_ok": int((status == "ok").sum()),
            "tasks_error": int((status != "ok").sum()), "computed_now": computed,
            "wall_s": wall_s, "package_version": PACKAGE_VERSION,
            "survived": "an outage of d hours is survived when the start's time is >= d; a "
                        "failed task or an unknown time survives nothing",
        },
        "curves": curve_rows(rows, spec.sizes, spec.controllers, spec.durations_h),
        "resilience": resilience_table(rows, spec.sizes, spec.controllers),
        "by_month_hour": month_hour_table(rows, spec.sizes, spec.controllers),
        "size_order": size_order(rows, spec.sizes, spec.controllers),
    }
