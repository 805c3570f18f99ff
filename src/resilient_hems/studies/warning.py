"""What a storm warning buys (``hems study warning``): the Irma week's outage met with 0, 3,
12 and 24 h of warning, the controller told of it or not.

The outage: the grid goes down at 2017-09-11 00:00-05:00 (:data:`OUTAGE_AT`), the first
step of the paper's week, so the outage's week is the paper's (same weather, same seven
days). We call that landfall: Irma came ashore in the Keys and at Marco Island on 10
September and its centre crossed north-central Florida in the night to the 11th, when
Gainesville lost its power; the paper's week starts then. A run starts when the warning
would come, ``warning_h`` before the outage, with the battery at half its capacity
(:data:`BATTERY_START_FRACTION`, 2700 Wh of the paper's 5400) and the fridge at its
configured start (2 degC), and lasts until the outage's week ends; the grid is up until
the outage (``[grid] outage_start``), at the scenario's import limit. The weather is the
bundled year (``gainesville_2017_15min.csv.gz``, resampled to 10 min), which covers the
days before the week (unless the configuration names its own file).

Each warning is run twice (:class:`WarningCase`): *told* (``[grid] warning_h`` = the
warning: from the warning on, the controller plans knowing which steps will have the
grid: the storm watch, ``control.supervisor``) and *not told* (``warning_h = 0``: normal
mode, the battery kept full and the loads passed through, until the grid goes). With 0 h
the two are the same run, made once. So "not told" measures what the hours of grid before
the outage give a house that keeps its battery full anyway, and "told" minus "not told"
what knowing the outage's time adds.

Reported over the outage's week only (the steps from :data:`OUTAGE_AT` on;
``metrics.run_metrics`` on them): the paper's fridge not served (h/day) and violation
(h/day), secondary not served (%), the food-safety verdicts (USDA, CDC), and the battery
energy and the fridge temperature at the outage's start; with the grid energy imported
before it.

Each run takes seconds, so the study runs them one after the other in this process. Each
finished run's row is appended at once to ``DIR/warning_rows.jsonl`` (one JSON object a
line, keyed like every study's task, ``resilience.task_key``: the scenario, controller,
package version and weather); a rerun of the same command skips the rows already there, so
a run that dies loses only itself. ``DIR/warning.json`` (the study, its rows) and
``DIR/warning.md`` (the table) are written at the end.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from resilient_hems.config import ScenarioConfig, to_toml
from resilient_hems.control.factory import variant
from resilient_hems.metrics import run_metrics
from resilient_hems.results import write_atomic, write_json, writing
from resilient_hems.sim.record import Col
from resilient_hems.studies.resilience import (
    PACKAGE_VERSION,
    load_weather,
    task_key,
    weather_sha256,
    year_weather,
)
from resilient_hems.studies.scenario import Scenario, resolve_scenario, run_scenario

OUTAGE_AT = pd.Timestamp("2017-09-11T00:00:00-05:00")
"""The outage's start: the first step of the paper's week (module docstring)."""

WARNINGS_H = (0.0, 3.0, 12.0, 24.0)
"""The warnings of the study [h]: the issue's 0, 12 and 24, and 3, shorter than the 3.7 h
normal charging takes to fill the battery from half (2700 Wh at 0.9 x 810 W), where the
not-told house meets the outage with its battery short."""

BATTERY_START_FRACTION = 0.5
"""The battery's energy at the run's start (the warning), as a share of its capacity."""

OUTAGE_DAYS = 7.0
"""The outage's week [d]: what the metrics are over."""

CONTROLLERS = ("baseline", "mpc")
"""The controller variants of the study by default."""

ROWS = "warning_rows.jsonl"
RESULTS = "warning.json"
TABLE = "warning.md"

METRICS = ("fridge_not_served_h_per_day", "fridge_violation_h_per_day",
           "secondary_not_served_pct", "food_safe_usda", "food_safe_cdc",
           "food_total_above_usda_h", "food_total_without_power_h", "battery_min_wh")
"""The run's metrics over the outage's week that a row keeps."""


@dataclass(frozen=True)
class WarningCase:
    """One run: the controller variant, the warning [h] and whether the controller is told
    of it (``[grid] warning_h`` = ``warning_h``, else 0)."""

    controller: str
    warning_h: float
    told: bool

    @property
    def label(self) -> str:
        told = "told" if self.told else "not told"
        return f"{self.controller}, {self.warning_h:g} h, {told}"


@dataclass(frozen=True)
class WarningSpec:
    """The study: its base configuration, controllers, warnings and the outage's length."""

    base: ScenarioConfig
    controllers: tuple[str, ...] = CONTROLLERS
    warnings_h: tuple[float, ...] = WARNINGS_H
    outage_days: float = OUTAGE_DAYS

    def __post_init__(self) -> None:
        for name in self.controllers:
            variant(name)  # a ValueError naming the known ones

    @classmethod
    def quick(cls, base: ScenarioConfig, controllers: tuple[str, ...] = CONTROLLERS
              ) -> WarningSpec:
        """The outage's first day, 0 and 12 h of warning (seconds)."""
        return cls(base, controllers, (0.0, 12.0), 1.0)

    def cases(self) -> list[WarningCase]:
        """Every run, by controller then warning, told before not told; a 0-h warning
        once (told or not, it is the same run)."""
        return [WarningCase(c, w, told) for c in self.controllers for w in self.warnings_h
                for told in ((True, False) if w > 0 else (False,))]

    def scenario(self, case: WarningCase) -> Scenario:
        """The case's scenario (module docstring), resolved on the base as every study's."""
        start = OUTAGE_AT - pd.Timedelta(hours=case.warning_h)
        layer = {
            "simulation": {"start": start.isoformat(),
                           "days": self.outage_days + case.warning_h / 24.0},
            "battery": {"initial_energy_wh":
                        BATTERY_START_FRACTION * self.base.battery.capacity_wh},
            "grid": {"outage_start": OUTAGE_AT.isoformat(),
                     "warning_h": case.warning_h if case.told else 0.0},
        }
        return resolve_scenario(self.base, case.controller,
                                options=[*year_weather(self.base),
                                         ("the warning study", layer)])


def outage_row(case: WarningCase, scenario: Scenario, ts: pd.DataFrame) -> dict[str, Any]:
    """The row of one run: the case, the state at the outage's start and the metrics over
    the outage's week (module docstring)."""
    cfg = scenario.config
    during = ts[ts.index >= OUTAGE_AT]
    before = ts[ts.index < OUTAGE_AT]
    metrics = run_metrics(during, cfg.simulation.step_s, cfg.fridge.t_low_c,
                          cfg.fridge.t_high_c, food=cfg.food_safety.rules(),
                          always_on_w=cfg.loads.always_on_w)
    first = during.iloc[0]
    return {
        "controller": case.controller, "warning_h": case.warning_h, "told": case.told,
        "battery_at_outage_wh": float(first[Col.E_BAT_WH.value]),
        "fridge_at_outage_c": float(first[Col.T_FR_C.value]),
        "grid_import_before_wh": float(before[Col.GRID_IMPORT_WH.value].sum()),
        "storm_watch_steps": int((before[Col.SOURCE.value] != "normal").sum()),
        **{k: metrics[k] for k in METRICS},
    }


def _read_rows(path: Path) -> dict[str, dict[str, Any]]:
    """The rows stored by key; a last line cut short by a run that died is dropped."""
    rows: dict[str, dict[str, Any]] = {}
    if not path.exists():
        return rows
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        rows[row["key"]] = row
    return rows


Notes = Callable[[str], None]


def run_warning(spec: WarningSpec, out: Path, notes: Notes = lambda _: None
                ) -> dict[str, Any]:
    """Run every case not stored yet in ``out`` (module docstring), each row appended as it
    finishes; then ``warning.json`` and ``warning.md``. Returns what ``warning.json``
    holds."""
    out.mkdir(parents=True, exist_ok=True)
    store = out / ROWS
    stored = _read_rows(store)
    weather = load_weather(spec.scenario(spec.cases()[0]).config)
    digest = weather_sha256(weather)
    rows = []
    for case in spec.cases():
        scenario = spec.scenario(case)
        key = task_key(to_toml(scenario.config), case.controller, digest)
        if key in stored:
            rows.append(stored[key])
            continue
        result = run_scenario(scenario, weather)
        row = {"key": key, **outage_row(case, scenario, result.timeseries)}
        with writing(store), store.open("a") as fh:
            fh.write(json.dumps(row) + "\n")
            fh.flush()
        rows.append(row)
        notes(f"{case.label}: done")
    summary = {
        "study": {"outage_at": OUTAGE_AT.isoformat(), "outage_days": spec.outage_days,
                  "warnings_h": list(spec.warnings_h), "controllers": list(spec.controllers),
                  "battery_start_fraction": BATTERY_START_FRACTION,
                  "package_version": PACKAGE_VERSION, "weather_sha256": digest},
        "rows": rows,
    }
    write_json(out / RESULTS, summary)
    write_atomic(out / TABLE, markdown_table(rows))
    return summary


TABLE_COLUMNS = ("controller", "warning h", "told", "battery at outage Wh",
                 "fridge at outage degC", "fridge not served h/d", "violation h/d",
                 "secondary not served %", "USDA safe", "CDC safe")


def table_cells(row: dict[str, Any]) -> list[str]:
    """A row's cells in :data:`TABLE_COLUMNS`' order."""
    told = "-" if row["warning_h"] == 0 else ("yes" if row["told"] else "no")

    def num(x: float, fmt: str) -> str:
        return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)

    return [row["controller"], f"{row['warning_h']:g}", told,
            num(row["battery_at_outage_wh"], ".0f"), num(row["fridge_at_outage_c"], ".2f"),
            num(row["fridge_not_served_h_per_day"], ".4f"),
            num(row["fridge_violation_h_per_day"], ".4f"),
            num(row["secondary_not_served_pct"], ".2f"),
            "yes" if row["food_safe_usda"] else "no", "yes" if row["food_safe_cdc"] else "no"]


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    """The rows as a Markdown table."""
    lines = ["| " + " | ".join(TABLE_COLUMNS) + " |",
             "|" + "---|" * len(TABLE_COLUMNS)]
    lines += ["| " + " | ".join(table_cells(r)) + " |" for r in rows]
    return "\n".join(lines) + "\n"
