"""The service's status page (SERVICE.md, "The status page"): what the controller is doing,
read from its log, for the family and for Home Assistant's iframe card.

``GET /`` an HTML page that reloads itself every :data:`REFRESH_S` seconds (a
``<meta http-equiv="refresh">``, no JavaScript); ``GET /status.json`` the same content as
data (:func:`status_data`); ``GET /plot.png`` the plot (:func:`render_plot`); HEAD of
each; any other path 404, any other method 405. Every text put in the page is escaped
(``html.escape``): an event's text comes from payloads anyone on the broker can send.

Read-only: the server opens ``state_dir/hems.sqlite`` only once the service has made it
(its schema version set; before that, and while there is no file, the page says "waiting
for the first step" with status 200), and opening a log of this version writes nothing.
The service writes it at the same time, which the log's write-ahead mode allows. A
change is noticed by SQLite's ``PRAGMA data_version`` on a read-only connection the
server keeps open, so a page that refreshes while nothing was committed reuses what it
read (a year of steps takes seconds to read) and the plot is drawn at most once per new
step or plan (cached by the last step's time and the plan's).

The functions are pure (:func:`status_data` of a log, :func:`status_of` of what it holds,
:func:`render_html` of the data, :func:`render_plot` of a frame and a plan); the server
(:func:`start_status_server`) is only glue.

Decisions (SERVICE.md says them too):

* mode: the last plan's ``mode`` (``normal``, ``storm watch``: the grid up and an outage
  expected within the horizon, ``outage``); without a plan, the grid's (``up``: normal,
  ``down``: outage). The grid: the service's state ``grid`` (``"up"``/``"down"``), else
  what the plan's mode says of it. Either unknown is shown as unknown.
* the fridge temperature and the battery energy are the last step's readings
  (``measured_*``); a reading that is missing is replaced by the estimator's (``est_*``)
  and labelled "estimate"; neither: unknown.
* the band, the step and the food rules: the scenario the service keeps in its state
  (``scenario_toml``, ``config.to_toml``'s text: ``[fridge]`` ``t_low_c``/``t_high_c``,
  ``[food_safety]``, ``[simulation]`` ``step_s``) where it is there, else 0-4 degC and
  ``food_safety.DEFAULT_RULES``.
* food safety so far (:func:`food_status`): ``food_safety.food_safety_metrics`` over the
  log's steps the way ``metrics.run_metrics`` calls it (the plant's temperatures; NaN is
  warm; a power flag that is not 1 is without power), but the last step is left out
  while its outcome has not arrived (``t_fr_next_c`` unknown: the step is still running).
  A rule's verdict is ``safe`` only if it holds with every unknown counted against it
  (warm, without power); ``unknown`` if it fails so but would hold were the unknowns
  favourable, or no step has finished; ``unsafe`` if it fails either way. So a verdict
  never rests on missing data being good.
* the last fallbacks: the steps whose ``source`` is not ``mpc``/``baseline``/``normal`` (a
  missed step's is empty), newest first, and the newest events.
"""

from __future__ import annotations

import html
import json
import logging
import math
import socket
import sqlite3
import threading
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, NamedTuple
from urllib.parse import urlsplit

import numpy as np
import pandas as pd

from resilient_hems.config import ConfigError, parse_config
from resilient_hems.food_safety import DEFAULT_RULES, FoodSafetyRules, food_safety_metrics
from resilient_hems.messages import DecisionSource
from resilient_hems.metrics import fridge_needs
from resilient_hems.report.status_figure import PLAN_LISTS, PlanSeries, status_plot
from resilient_hems.service.codec import ServiceMode
from resilient_hems.service.log import (
    FILENAME,
    MISSED_ERROR,
    SavedPlan,
    ServiceLog,
)
from resilient_hems.sim.record import Col

log = logging.getLogger(__name__)

REFRESH_S = 5
"""The page reloads itself this often [s]."""
WINDOW = pd.Timedelta(hours=24)
"""The plot shows the readings this far back and the plan this far ahead."""
LAST_N = 10
"""Fallback steps and events listed, newest first."""
WAITING = "waiting for the first step"
"""What the page says before the service has logged a step."""
SCENARIO_KEY = "scenario_toml"
"""The service's state holding its scenario as TOML (``config.to_toml``; ``hems serve``'s
``service.serve.SCENARIO_KEY``, which this module cannot import: serve imports it)."""
GRID_KEY = "grid"
"""The service's state holding the grid's last status, ``"up"`` or ``"down"``."""
DEFAULT_BAND_C = (0.0, 4.0)
"""The fridge band without a stored configuration [degC] (``config.FridgeConfig``)."""
DEFAULT_STEP_S = 600
"""The step without a stored configuration, plan or two steps to tell it by [s]."""
NORMAL_SOURCES = (DecisionSource.MPC.value, DecisionSource.BASELINE.value,
                  DecisionSource.NORMAL.value)
"""Sources of a step that is no fallback (``normal``: the grid up, the supervisor's normal
mode, which is what the house should do then, not a link of the fallback chain)."""
MODES = {ServiceMode.NORMAL.value: "up", ServiceMode.STORM_WATCH.value: "up",
         ServiceMode.OUTAGE.value: "down"}
"""A plan's modes and the grid each means (SERVICE.md, "The plan"); a grid alone tells
the first mode that means it (up: normal, the watch being the plan's to say)."""


# -- what the log holds --------------------------------------------------------------------------

class LogView(NamedTuple):
    """What the page shows, read from a log at once (:func:`read_view`)."""

    frame: pd.DataFrame
    events: pd.DataFrame
    plan: SavedPlan | None
    config: Any
    grid: Any


def read_view(service_log: ServiceLog) -> LogView:
    """Everything the page needs from ``service_log`` (read only)."""
    return LogView(service_log.frame(), service_log.events(), service_log.last_plan(),
                   service_log.state_get(SCENARIO_KEY), service_log.state_get(GRID_KEY))


@dataclass(frozen=True)
class Settings:
    """The fridge band [degC], the step [s] (None: not stored) and the food rules of a log,
    and whether they came from its stored configuration."""

    t_low_c: float = DEFAULT_BAND_C[0]
    t_high_c: float = DEFAULT_BAND_C[1]
    step_s: float | None = None
    rules: FoodSafetyRules = DEFAULT_RULES
    from_log: bool = False


def _finite(value: Any) -> float | None:
    """``value`` as a finite float, or None (bools are no numbers)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        return None
    out = float(value)
    return out if math.isfinite(out) else None


def settings_of(config: Any) -> Settings:
    """The settings of a stored scenario: its TOML text (``config.to_toml``) or a mapping of
    its sections, validated as a scenario where it is one (``config.parse_config``), else
    read field by field; the defaults where it is absent or a field is unusable."""
    if isinstance(config, str):
        try:
            config = tomllib.loads(config)
        except tomllib.TOMLDecodeError:
            return Settings()
    if not isinstance(config, Mapping):
        return Settings()
    try:
        cfg = parse_config(dict(config), "the service's scenario")
    except (ConfigError, TypeError, ValueError):
        pass
    else:
        return Settings(cfg.fridge.t_low_c, cfg.fridge.t_high_c, float(cfg.simulation.step_s),
                        cfg.food_safety.rules(), True)
    fridge = config.get("fridge") if isinstance(config.get("fridge"), Mapping) else {}
    low, high = _finite(fridge.get("t_low_c")), _finite(fridge.get("t_high_c"))
    band = (low, high) if low is not None and high is not None and low < high else None
    simulation = config.get("simulation")
    step = _finite(simulation.get("step_s")) if isinstance(simulation, Mapping) else None
    rules, from_rules = DEFAULT_RULES, False
    food = config.get("food_safety")
    if isinstance(food, Mapping):
        fields = {k: _finite(food.get(k)) for k in ("usda_temp_c", "usda_max_h",
                                                      "cdc_max_no_power_h")}
        try:
            rules = FoodSafetyRules(**{k: v for k, v in fields.items() if v is not None})
            from_rules = any(v is not None for v in fields.values())
        except ValueError:
            rules = DEFAULT_RULES
    return Settings(*(band or DEFAULT_BAND_C), step if step and step > 0 else None, rules,
                    band is not None or from_rules or bool(step))


def _iso(time: Any) -> str | None:
    return None if time is None else pd.Timestamp(time).isoformat()


def _num(value: Any) -> float | None:
    """A number for JSON: NaN and inf are None."""
    return _finite(value)


def _step_s(frame: pd.DataFrame, settings: Settings, plan: SavedPlan | None) -> float:
    """The run's step: the configuration's, the plan's, the log's steps', or the default."""
    if settings.step_s:
        return settings.step_s
    if plan is not None and isinstance(plan.plan, Mapping):
        step = _finite(plan.plan.get("step_s"))
        if step and step > 0:
            return step
    if len(frame) >= 2:
        index = pd.DatetimeIndex(frame.index)
        return float(np.median((index[1:] - index[:-1]).total_seconds()))
    return float(DEFAULT_STEP_S)


def _series(values: Any) -> list[float]:
    """A plan's list as floats (anything not a number: NaN); not a list: empty."""
    if not isinstance(values, list):
        return []
    return [v if (v := _finite(x)) is not None else math.nan for x in values]




def plan_series(plan: SavedPlan | None, step_s: float) -> PlanSeries | None:
    """``plan`` read defensively (a list too short, a value that is no number: NaN; a step
    that is not positive: ``step_s``); None: no plan saved."""
    if plan is None:
        return None
    body = plan.plan if isinstance(plan.plan, Mapping) else {}
    own = _finite(body.get("step_s"))
    step = own if own and own > 0 else step_s
    lists = {k: _series(body.get(k)) for k in PLAN_LISTS}
    n = max((len(v) for v in lists.values()), default=0)
    arrays = {k: np.array(v + [math.nan] * (n - len(v)), dtype=float) for k, v in lists.items()}
    times = pd.DatetimeIndex([plan.time + pd.Timedelta(seconds=step * (k + 1))
                              for k in range(n)])
    mode, source = body.get("mode"), body.get("source")
    return PlanSeries(plan.time, step, mode if isinstance(mode, str) else None,
                      source if isinstance(source, str) else None, times, **arrays)


# -- food safety -------------------------------------------------------------------------------

USDA_RULE = "more than {h:g} h above {c:.1f} °C ({f:.0f} °F) in all"
CDC_RULE = "{h:g} h or more without power in all"


def _pending(frame: pd.DataFrame) -> bool:
    """Whether the last step is still running: it ran and its outcome (the temperature at
    its end) has not arrived."""
    if frame.empty:
        return False
    last = frame.iloc[-1]
    return last[Col.STEP_ERROR.value] != MISSED_ERROR and math.isnan(
        float(last[Col.T_FR_NEXT_C.value]))


def _rule_verdict(worst_safe: bool, best_safe: bool, steps: int) -> str:
    if steps == 0:
        return "unknown"
    if worst_safe:
        return "safe"
    return "unknown" if best_safe else "unsafe"


def food_status(frame: pd.DataFrame, step_s: float, t_high_c: float = DEFAULT_BAND_C[1],
                rules: FoodSafetyRules = DEFAULT_RULES) -> dict[str, Any]:
    """Food safety so far by the USDA and CDC rules (module docstring): per rule its
    ``verdict`` (``safe``/``unsafe``/``unknown``), the time it counts (``total_h``,
    ``longest_h``, with every unknown counted against the food), ``unsafe_since`` (when
    it failed so counted; None: it did not), ``unknown`` (samples or steps not known) and
    the ``rule``; ``through`` the end of the last step counted, ``pending`` the step left
    out while it runs."""
    pending = _pending(frame)
    done = frame.iloc[:-1] if pending else frame
    n = len(done)
    out: dict[str, Any] = {
        "steps": n,
        "through": _iso(done.index[-1] + pd.Timedelta(seconds=step_s)) if n else None,
        "pending": _iso(frame.index[-1]) if pending else None,
    }
    usda_text = USDA_RULE.format(h=rules.usda_max_h, c=rules.usda_temp_c,
                                 f=rules.usda_temp_c * 9 / 5 + 32)
    cdc_text = CDC_RULE.format(h=rules.cdc_max_no_power_h)
    if n == 0:
        empty = {"verdict": "unknown", "total_h": 0.0, "longest_h": 0.0, "unsafe_since": None,
                 "unknown": 0}
        return {**out, "usda": {**empty, "rule": usda_text}, "cdc": {**empty, "rule": cdc_text}}
    times = pd.DatetimeIndex(done.index)
    t0 = done[Col.T_FR_C.value].to_numpy(dtype=float)
    t1 = done[Col.T_FR_NEXT_C.value].to_numpy(dtype=float)
    fridge_on = done[Col.PLANT_FRIDGE_ON.value].to_numpy()
    available = done[Col.PLANT_FRIDGE_POWER_AVAILABLE.value].to_numpy()
    needed, _ = fridge_needs(done, t_high_c)
    # worst case, as metrics.run_metrics reads the records (NaN warm, a flag not 1: without
    # power), and a fridge of unknown temperature needing power
    worst = food_safety_metrics(times, t0, t1, needed | np.isnan(t0), fridge_on == 1,
                                available == 1, step_s, t_high_c, rules)
    # best case: every unknown favourable (cool, powered, power there)
    best = food_safety_metrics(times, np.nan_to_num(t0, nan=-np.inf),
                               np.nan_to_num(t1, nan=-np.inf), needed, fridge_on != 0,
                               available != 0, step_s, t_high_c, rules)
    unknown_power = int(((fridge_on != 0) & (fridge_on != 1)
                         | (available != 0) & (available != 1)).sum())
    for key, text, unknown in (("usda", usda_text, worst["fridge_temperature_nan_samples"]),
                               ("cdc", cdc_text, unknown_power)):
        total = "food_total_above_usda_h" if key == "usda" else "food_total_without_power_h"
        longest = ("food_longest_above_usda_h" if key == "usda"
                   else "food_longest_without_power_h")
        out[key] = {
            "verdict": _rule_verdict(bool(worst[f"food_safe_{key}"]),
                                     bool(best[f"food_safe_{key}"]), n),
            "total_h": float(worst[total]),
            "longest_h": float(worst[longest]),
            "unsafe_since": worst[f"food_unsafe_since_{key}"],
            "unknown": int(unknown),
            "rule": text,
        }
    return out


# -- the page's data ---------------------------------------------------------------------------

def _text(value: Any) -> str:
    return "" if value is None or value is pd.NA else str(value)


def _reading(row: pd.Series, measured: Col, estimate: Col) -> dict[str, Any]:
    value = _num(row[measured.value])
    if value is not None:
        return {"value": value, "from": "measured"}
    value = _num(row[estimate.value])
    return {"value": value, "from": "estimate" if value is not None else None}


def _mode_and_grid(plan: PlanSeries | None, grid: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    plan_mode = plan.mode if plan is not None and plan.mode in MODES else None
    grid_state = grid if grid in MODES.values() else None
    if plan_mode is not None:
        mode = {"value": plan_mode, "from": "plan"}
    elif grid_state is not None:
        mode = {"value": next(m for m, g in MODES.items() if g == grid_state), "from": "grid"}
    else:
        mode = {"value": None, "from": None}
    if grid_state is not None:
        grid_out = {"value": grid_state, "from": "service"}
    elif plan_mode is not None:
        grid_out = {"value": MODES[plan_mode], "from": "plan mode"}
    else:
        grid_out = {"value": None, "from": None}
    return mode, grid_out


def _history(frame: pd.DataFrame) -> dict[str, list[Any]]:
    recent = frame if frame.empty else frame[frame.index > frame.index[-1] - WINDOW]
    out: dict[str, list[Any]] = {"times": [_iso(t) for t in recent.index]}
    for col in (Col.MEASURED_T_FR_C, Col.MEASURED_E_BAT_WH, Col.EST_T_FR_C, Col.EST_E_BAT_WH):
        out[col.value] = [_num(v) for v in recent[col.value]]
    for col in (Col.CMD_U_FR, Col.CMD_U_S):
        out[col.value] = [int(v) for v in recent[col.value]]
    return out


def _plan_data(plan: PlanSeries | None) -> dict[str, Any] | None:
    if plan is None:
        return None
    return {
        "time": _iso(plan.time), "step_s": plan.step_s, "mode": plan.mode,
        "source": plan.source, "horizon": len(plan.times),
        "times": [_iso(t) for t in plan.times],
        **{k: [_num(v) for v in getattr(plan, k)] for k in PLAN_LISTS},
    }


def _fallbacks(frame: pd.DataFrame) -> tuple[int, list[dict[str, Any]]]:
    sources = frame[Col.SOURCE.value].astype(str).to_numpy()
    rows = frame[~np.isin(sources, NORMAL_SOURCES)]
    listed = rows.iloc[::-1].iloc[:LAST_N]
    return len(rows), [
        {"time": _iso(t), "source": _text(r[Col.SOURCE.value]),
         "status": _text(r[Col.SOLVE_STATUS.value]), "error": _text(r[Col.STEP_ERROR.value])}
        for t, r in listed.iterrows()]


def _events(events: pd.DataFrame) -> list[dict[str, Any]]:
    listed = events.iloc[::-1].iloc[:LAST_N]
    return [{"time": _iso(r["time"]), "kind": _text(r["kind"]), "text": _text(r["text"])}
            for _, r in listed.iterrows()]


def waiting_data(message: str = WAITING) -> dict[str, Any]:
    """The data of a page with no step to show (no log yet, or one without a step)."""
    return {"status": "waiting", "message": message}


def status_of(view: LogView) -> dict[str, Any]:
    """The page's data (JSON's types; NaN is None) from what a log holds: ``status``
    (``running``, or ``waiting`` before the first step), ``mode`` and ``grid`` (each a
    ``value`` and where it came ``from``), ``last_step``, ``fridge_temperature_c`` and
    ``battery_energy_wh`` (``value``, ``from``: ``measured``/``estimate``/None),
    ``band_c``, ``step_s``, ``food_safety`` (:func:`food_status`), ``fallbacks`` and
    ``events`` (newest first, at most :data:`LAST_N`), ``history`` (the last 24 h of
    readings and commands), ``plan`` (:func:`plan_series`, None: none saved)."""
    frame = view.frame
    settings = settings_of(view.config)
    step_s = _step_s(frame, settings, view.plan)
    plan = plan_series(view.plan, step_s)
    mode, grid = _mode_and_grid(plan, view.grid)
    data: dict[str, Any] = {
        "status": "running", "message": None, "mode": mode, "grid": grid,
        "band_c": {"low": settings.t_low_c, "high": settings.t_high_c,
                   "from": "log" if settings.from_log else "default"},
        "step_s": step_s, "steps": len(frame),
        "missed_steps": int((frame[Col.STEP_ERROR.value] == MISSED_ERROR).sum()),
        "events": _events(view.events), "plan": _plan_data(plan),
    }
    if frame.empty:
        return {**data, **waiting_data(), "last_step": None, "fridge_temperature_c": None,
                "battery_energy_wh": None, "food_safety": None, "fallbacks": [],
                "fallback_steps": 0, "history": _history(frame)}
    last = frame.iloc[-1]
    missed = last[Col.STEP_ERROR.value] == MISSED_ERROR
    count, fallbacks = _fallbacks(frame)
    return {
        **data,
        "last_step": {"time": _iso(frame.index[-1]), "status": "missed" if missed else "ran",
                      "source": _text(last[Col.SOURCE.value]),
                      "error": _text(last[Col.STEP_ERROR.value])},
        "fridge_temperature_c": _reading(last, Col.MEASURED_T_FR_C, Col.EST_T_FR_C),
        "battery_energy_wh": _reading(last, Col.MEASURED_E_BAT_WH, Col.EST_E_BAT_WH),
        "food_safety": food_status(frame, step_s, settings.t_high_c, settings.rules),
        "fallback_steps": count, "fallbacks": fallbacks,
        "history": _history(frame),
    }


def status_data(service_log: ServiceLog) -> dict[str, Any]:
    """The page's data from ``service_log`` (:func:`status_of`)."""
    return status_of(read_view(service_log))


def to_json(data: Mapping[str, Any]) -> str:
    """``data`` as strict JSON (no NaN)."""
    return json.dumps(data, allow_nan=False, ensure_ascii=False, indent=1)


# -- the page -----------------------------------------------------------------------------------

def _e(value: Any) -> str:
    return html.escape(_text(value), quote=True)


def _when(iso: str | None) -> str:
    """``2017-09-11T05:50:00-05:00`` as ``2017-09-11 05:50 UTC-05:00``."""
    if not iso:
        return "unknown"
    t = pd.Timestamp(iso)
    off = t.strftime("%z")
    zone = f" UTC{off[:3]}:{off[3:]}" if off else ""
    return t.strftime("%Y-%m-%d %H:%M") + zone


def _value(reading: Mapping[str, Any] | None, fmt: str, unit: str) -> str:
    if not reading or reading.get("value") is None:
        return '<span class="big unknown">unknown</span><span class="note">no reading, no ' \
               'estimate</span>'
    label = "measured" if reading["from"] == "measured" else "estimate (no reading)"
    return (f'<span class="big">{_e(format(reading["value"], fmt))} {_e(unit)}</span>'
            f'<span class="note">{_e(label)}</span>')


_VERDICT_TEXT = {"safe": "safe so far", "unsafe": "unsafe", "unknown": "not known safe"}


def _food_rule(name: str, rule: Mapping[str, Any] | None, what: str) -> str:
    if not rule:
        return ""
    verdict = rule["verdict"]
    lines = [f"{rule['total_h']:.2f} h {what} in all (longest {rule['longest_h']:.2f} h)"]
    if rule.get("unsafe_since") and verdict != "safe":
        lines.append(("failed at " if verdict == "unsafe" else "may have failed at ")
                     + _when(rule["unsafe_since"]))
    if rule.get("unknown"):
        lines.append(f"{rule['unknown']} unknown, counted against the food")
    details = "".join(f"<li>{_e(x)}</li>" for x in lines)
    return (f'<div class="rule"><span class="tag {_e(verdict)}">{_e(name)}: '
            f'{_e(_VERDICT_TEXT.get(verdict, verdict))}</span>'
            f'<span class="note">{_e(rule["rule"])}</span><ul>{details}</ul></div>')


_CSS = """
body { font-family: 'DejaVu Sans', Arial, sans-serif; margin: 0; background: #f3f4f6;
       color: #111827; font-size: 16px; }
header { display: flex; gap: 24px; align-items: center; padding: 14px 24px;
         background: #1f2937; color: #f9fafb; flex-wrap: wrap; }
header h1 { font-size: 22px; margin: 0 16px 0 0; }
main { padding: 16px 24px; }
.cards { display: flex; gap: 16px; flex-wrap: wrap; }
.card { background: #fff; border-radius: 8px; padding: 10px 16px; min-width: 200px;
        box-shadow: 0 1px 2px rgba(0,0,0,.15); flex: 1; }
.card h2 { font-size: 14px; text-transform: uppercase; letter-spacing: .05em;
           color: #4b5563; margin: 0 0 6px 0; }
.big { font-size: 30px; font-weight: bold; display: block; }
.mid { font-size: 20px; font-weight: bold; display: block; margin: 4px 0; }
.note { color: #4b5563; font-size: 13px; display: block; }
.unknown { color: #6b7280; }
.tag { display: inline-block; padding: 3px 10px; border-radius: 12px; font-weight: bold; }
.mode-outage { background: #dc2626; color: #fff; }
.mode-normal { background: #16a34a; color: #fff; }
.mode-storm-watch { background: #7c3aed; color: #fff; }
.mode-unknown, .tag.unknown { background: #f59e0b; color: #111827; }
.tag.safe { background: #16a34a; color: #fff; }
.tag.unsafe { background: #dc2626; color: #fff; }
.rule ul { margin: 4px 0 8px 0; padding-left: 20px; font-size: 13px; }
.plot { margin: 12px 0; background: #fff; border-radius: 8px; padding: 8px;
        box-shadow: 0 1px 2px rgba(0,0,0,.15); }
.plot img { width: 100%; max-width: 1200px; display: block; margin: auto; }
table { border-collapse: collapse; width: 100%; background: #fff; font-size: 13px; }
th, td { text-align: left; padding: 4px 8px; border-bottom: 1px solid #e5e7eb;
         vertical-align: top; }
th { background: #e5e7eb; }
.lists { display: flex; gap: 16px; flex-wrap: wrap; }
.lists section { flex: 1; min-width: 420px; }
.lists h2 { font-size: 16px; margin: 8px 0; }
td.text { overflow-wrap: anywhere; }
td.when { white-space: nowrap; }
"""


def _table(headers: Sequence[str], rows: Sequence[Sequence[Any]], empty: str) -> str:
    if not rows:
        return f'<p class="note">{_e(empty)}</p>'
    head = "".join(f"<th>{_e(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f'<td class="{"text" if i else "when"}">{_e(c)}</td>'
                                    for i, c in enumerate(row)) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _page(title: str, body: str, refresh_s: float) -> str:
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta http-equiv="refresh" content="{_e(format(refresh_s, "g"))}">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>{_e(title)}</title><style>{_CSS}</style></head>"
            f"<body>{body}</body></html>\n")


def _on_off(value: float | None) -> str:
    return "unknown" if value is None else "on" if value >= 0.5 else "off"


def render_html(data: Mapping[str, Any], refresh_s: float = REFRESH_S) -> str:
    """The status page of ``data`` (:func:`status_of`, :func:`waiting_data`), every text
    escaped; it reloads itself every ``refresh_s`` seconds."""
    if data.get("status") != "running":
        message = data.get("message") or WAITING
        events = data.get("events") or []
        body = (f'<header><h1>Resilient HEMS</h1><span class="tag mode-unknown">'
                f"{_e(message)}</span></header><main>"
                f'<p id="waiting">{_e(message)}: this page reloads itself every '
                f"{_e(format(refresh_s, 'g'))} s.</p>"
                + (_table(["time", "kind", "text"],
                          [(_when(x["time"]), x["kind"], x["text"]) for x in events], "")
                   if events else "")
                + "</main>")
        return _page(f"HEMS: {message}", body, refresh_s)
    mode = data["mode"]["value"] or "unknown"
    mode_from = {"plan": "from the plan", "grid": "from the grid"}.get(data["mode"]["from"],
                                                                      "no plan, grid unknown")
    grid = data["grid"]["value"] or "unknown"
    last = data["last_step"]
    band = data["band_c"]
    header = (
        f'<header><h1>Resilient HEMS</h1>'
        f'<span>mode <span id="mode" class="tag mode-{_e(mode.replace(" ", "-"))}">'
        f'{_e(mode)}</span> '
        f'<span class="note" style="display:inline;color:#d1d5db">{_e(mode_from)}</span>'
        f"</span><span>grid <b id=\"grid\">{_e(grid)}</b></span>"
        f'<span>last step <b id="last-step">{_e(_when(last["time"]))}</b>'
        + (" (missed)" if last["status"] == "missed" else "")
        + f"</span><span>{_e(data['steps'])} steps logged, {_e(data['missed_steps'])} missed"
        f"</span></header>")
    fridge = (f'<div class="card" id="fridge"><h2>Fridge temperature</h2>'
              f'{_value(data["fridge_temperature_c"], ".1f", "°C")}'
              f'<span class="note">band {_e(format(band["low"], "g"))}–'
              f'{_e(format(band["high"], "g"))} °C</span></div>')
    battery = (f'<div class="card" id="battery"><h2>Battery energy</h2>'
               f'{_value(data["battery_energy_wh"], ".0f", "Wh")}</div>')
    food = data["food_safety"]
    through = (f"through {_when(food['through'])}" if food["through"]
               else "no step has finished yet")
    if food["pending"]:
        through += f"; the step of {_when(food['pending'])} is still running"
    food_card = ('<div class="card" id="food"><h2>Food safety so far</h2>'
                 + _food_rule("USDA", food["usda"], "warm")
                 + _food_rule("CDC", food["cdc"], "without power")
                 + f'<span class="note">{_e(through)}</span></div>')
    plan = data["plan"]
    if plan and plan["horizon"]:
        plan_body = (f'<span class="mid">fridge {_e(_on_off(plan["u_fr"][0]))}</span>'
                     f'<span class="mid">secondary {_e(_on_off(plan["u_s"][0]))}</span>'
                     f'<span class="note">next step; {_e(plan["source"] or "")} plan of '
                     f'{_e(_when(plan["time"]))}, {_e(plan["horizon"])} steps</span>')
    elif plan:
        plan_body = (f'<span class="big unknown">no plan</span><span class="note">'
                     f'{_e(plan["source"] or "")} step of {_e(_when(plan["time"]))}</span>')
    else:
        plan_body = '<span class="big unknown">no plan</span>'
    plan_card = f'<div class="card" id="plan"><h2>Plan</h2>{plan_body}</div>'
    fallbacks = _table(["step", "source", "status", "error"],
                       [(_when(x["time"]), x["source"] or "(missed)", x["status"], x["error"])
                        for x in data["fallbacks"]], "no fallback: every step was planned")
    events = _table(["time", "kind", "text"],
                    [(_when(x["time"]), x["kind"], x["text"]) for x in data["events"]],
                    "no event logged")
    body = (header + "<main>"
            f'<div class="cards">{fridge}{battery}{food_card}{plan_card}</div>'
            '<div class="plot"><img src="/plot.png" alt="fridge temperature, battery energy '
            'and the circuits: the last 24 h measured and the plan for the next 24 h"></div>'
            '<div class="lists">'
            f'<section id="fallbacks"><h2>Last fallbacks ({_e(data["fallback_steps"])} '
            f"steps in all)</h2>{fallbacks}</section>"
            f'<section id="events"><h2>Last events</h2>{events}</section></div>'
            "</main>")
    return _page(f"HEMS: {mode}", body, refresh_s)


# -- the plot ------------------------------------------------------------------------------------

def render_plot(frame: pd.DataFrame, plan: SavedPlan | PlanSeries | None,
                band: tuple[float, float] = DEFAULT_BAND_C, step_s: float | None = None,
                ) -> bytes:
    """The page's plot (``report.status_figure.status_plot``) of ``frame`` and ``plan``:
    ``step_s`` the step of the frame (default: its steps', or the plan's)."""
    step = step_s or _step_s(frame, Settings(), plan if isinstance(plan, SavedPlan) else None)
    series = plan_series(plan, step) if isinstance(plan, SavedPlan) or plan is None else plan
    return status_plot(frame, series, band, step, WINDOW, WAITING,
                       DEFAULT_RULES.usda_temp_c)


# -- the server --------------------------------------------------------------------------------

class _Snapshot(NamedTuple):
    view: LogView | None
    data: dict[str, Any]


class _IPv6Server(ThreadingHTTPServer):
    """The server on an IPv6 address (``::1``, ``::``): the stdlib's binds IPv4 only."""

    address_family = socket.AF_INET6


class StatusServer:
    """The status page of the log in ``state_dir`` (module docstring), served by a
    ``ThreadingHTTPServer`` in a daemon thread from :func:`start_status_server`:
    :attr:`port` the bound port, :attr:`url` the page's address, :meth:`close` to stop.
    :attr:`plot_renders` counts the plots drawn (one per new step or plan)."""

    def __init__(self, state_dir: Path | str, host: str = "127.0.0.1", port: int = 0,
                 refresh_s: float = REFRESH_S):
        self.state_dir = Path(state_dir)
        self.path = self.state_dir / FILENAME
        self.refresh_s = refresh_s
        self.plot_renders = 0
        self._lock = threading.Lock()  # the snapshot and its watcher
        self._plot_lock = threading.Lock()
        self._watch: sqlite3.Connection | None = None
        self._watch_key: tuple[Any, ...] | None = None
        self._snapshot: _Snapshot | None = None
        self._snapshot_key: tuple[Any, ...] | None = None
        self._plot: tuple[tuple[Any, ...], bytes] | None = None
        server = _IPv6Server if ":" in host else ThreadingHTTPServer
        self._httpd = server((host, port), _Handler)
        self._httpd.status_server = self  # type: ignore[attr-defined]
        self.host = host
        self.port: int = self._httpd.server_address[1]
        self._thread = threading.Thread(target=self._httpd.serve_forever,
                                        name=f"hems-status-{self.port}", daemon=True)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def start(self) -> StatusServer:
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop serving and release the port and the log (again: nothing)."""
        if self._thread.is_alive():
            self._httpd.shutdown()
            self._thread.join(5)
        self._httpd.server_close()
        with self._lock:
            self._drop_watch()

    def __enter__(self) -> StatusServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # the log, read when it changed
    def _drop_watch(self) -> None:
        if self._watch is not None:
            self._watch.close()
        self._watch, self._watch_key = None, None

    def _version(self) -> tuple[Any, ...] | None:
        """What changes with every commit to the log: its file's identity and SQLite's
        data version on the watcher; None: no log of this version made yet."""
        try:
            st = self.path.stat()
        except FileNotFoundError:
            self._drop_watch()
            return None
        ident = (st.st_dev, st.st_ino)
        if self._watch is None or self._watch_key != ident:
            self._drop_watch()
            self._watch = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True,
                                          isolation_level=None, check_same_thread=False)
            self._watch_key = ident
        version = self._watch.execute("PRAGMA user_version").fetchone()[0]
        if version == 0 and not self._watch.execute(
                "SELECT COUNT(*) FROM sqlite_master").fetchone()[0]:
            return None  # the service is making it (a file with tables: ServiceLog refuses it)
        return (*ident, version, self._watch.execute("PRAGMA data_version").fetchone()[0])

    def snapshot(self) -> _Snapshot:
        """The log's view and the page's data, read again only when the log changed."""
        with self._lock:
            key = self._version()
            if key is None:
                self._snapshot = None
                return _Snapshot(None, waiting_data())
            if self._snapshot is not None and self._snapshot_key == key:
                return self._snapshot
            # a log of another version: ServiceLog refuses it, saying why, in one line
            with ServiceLog(self.state_dir) as service_log:
                view = read_view(service_log)
            self._snapshot, self._snapshot_key = _Snapshot(view, status_of(view)), key
            return self._snapshot

    def plot(self, snapshot: _Snapshot) -> bytes:
        """The plot of ``snapshot``, drawn once per last step and plan."""
        view = snapshot.view
        if view is None or (view.frame.empty and view.plan is None):
            key: tuple[Any, ...] = ("waiting",)
        else:
            key = (_iso(view.frame.index[-1]) if not view.frame.empty else None,
                   None if view.plan is None else _iso(view.plan.time))
        with self._plot_lock:
            if self._plot is not None and self._plot[0] == key:
                return self._plot[1]
            if view is None:
                png = render_plot(pd.DataFrame(), None)
            else:
                band = snapshot.data["band_c"]
                png = render_plot(view.frame, view.plan, (band["low"], band["high"]),
                                  snapshot.data["step_s"])
            self.plot_renders += 1
            self._plot = (key, png)
            return png


class _Handler(BaseHTTPRequestHandler):
    server_version = "hems-status"
    protocol_version = "HTTP/1.0"

    def log_message(self, format: str, *args: Any) -> None:
        log.debug("%s %s", self.address_string(), format % args)

    def do_GET(self) -> None:
        self._respond(send_body=True)

    def do_HEAD(self) -> None:
        self._respond(send_body=False)

    def _not_allowed(self) -> None:
        self._send(HTTPStatus.METHOD_NOT_ALLOWED, "text/plain; charset=utf-8",
                   b"only GET and HEAD\n", True, {"Allow": "GET, HEAD"})

    do_POST = do_PUT = do_DELETE = do_PATCH = do_OPTIONS = _not_allowed

    def _route(self) -> tuple[HTTPStatus, str, bytes]:
        server: StatusServer = self.server.status_server  # type: ignore[attr-defined]
        route = urlsplit(self.path).path
        if route not in ("/", "/index.html", "/status.json", "/plot.png"):
            return (HTTPStatus.NOT_FOUND, "text/html; charset=utf-8",
                    _page("not found", f"<main><h1>404</h1><p>no page {_e(route)}: the "
                          'status is at <a href="/">/</a></p></main>', 3600).encode())
        snapshot = server.snapshot()
        if route == "/status.json":
            return HTTPStatus.OK, "application/json", to_json(snapshot.data).encode()
        if route == "/plot.png":
            return HTTPStatus.OK, "image/png", server.plot(snapshot)
        return (HTTPStatus.OK, "text/html; charset=utf-8",
                render_html(snapshot.data, server.refresh_s).encode())

    def _respond(self, send_body: bool) -> None:
        try:
            code, ctype, body = self._route()
        except Exception as exc:  # the page says what is wrong; the server goes on
            log.exception("status page %s", self.path)
            message = " ".join(str(exc).split()) or type(exc).__name__
            code, ctype = HTTPStatus.INTERNAL_SERVER_ERROR, "text/html; charset=utf-8"
            body = _page("HEMS: error", f"<main><h1>The log cannot be read</h1><p>"
                         f"{_e(message)}</p></main>", REFRESH_S).encode()
        self._send(code, ctype, body, send_body)

    def _send(self, code: HTTPStatus, ctype: str, body: bytes, send_body: bool,
              headers: Mapping[str, str] | None = None) -> None:
        try:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            for name, value in (headers or {}).items():
                self.send_header(name, value)
            self.end_headers()
            if send_body:
                self.wfile.write(body)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the browser went away


def start_status_server(state_dir: Path, host: str = "127.0.0.1", port: int = 0,
                        refresh_s: float = REFRESH_S) -> StatusServer:
    """Serve the status page of the log in ``state_dir`` on ``host:port`` (0: a free port)
    from a daemon thread; :meth:`StatusServer.close` stops it."""
    return StatusServer(state_dir, host, port, refresh_s).start()


__all__ = [
    "LogView",
    "PlanSeries",
    "Settings",
    "StatusServer",
    "food_status",
    "plan_series",
    "read_view",
    "render_html",
    "render_plot",
    "settings_of",
    "start_status_server",
    "status_data",
    "status_of",
    "waiting_data",
]
