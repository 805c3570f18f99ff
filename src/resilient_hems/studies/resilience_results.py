"""The results of a year of outage windows (``studies.resilience``): the rows on disk (the
Parquet dataset ``windows.parquet``, one row per task, :func:`read_windows`), what they say
per size and controller (the table of ``summary.json``) and by start month (the heat map),
and the cheapest size meeting a target.

The store is ``studies.store``'s, its columns typed for window rows (:data:`WINDOW_COLUMN_TYPES`).
A window counts as *served* when the fridge got power every time it needed it
(``fridge_not_served_h_per_day == 0``), as served *within tolerance* when it went without for
at most ``tolerance_h`` hours per day, and as *food safe* by the run's USDA and CDC verdicts
(``food_safety``): safe only where the rule says safe for good (:func:`safe_verdicts`: a
window without a verdict, or whose spell above the limit was still adding up at its end,
"safe so far", is not). Shares are over the windows that ran (status ``ok``); a size with a
failed window is reported with its error count and is never chosen as the cheapest.

Targets are one comparison, ``METRIC OP NUMBER`` (``fridge_ok>=0.95``): a share of the
table (:data:`TARGET_METRICS`), one of ``>= > <= <``, and a share in [0, 1].
"""

from __future__ import annotations

import difflib
import math
import operator
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from resilient_hems.studies.store import read_rows, study_row_types

WINDOW_COLUMN_TYPES: dict[str, pa.DataType] = study_row_types({
    "size": pa.string(), "panels": pa.int64(), "strings": pa.int64(),
    "cost_usd": pa.float64(), "controller": pa.string(), "start": pa.string(),
    "end": pa.string(), "month": pa.int64(), "days": pa.float64(),
})
"""A window row's own columns, typed so that every part agrees on them (``store``): the
study's labels, then the columns of every study's row; the run's metrics follow them with
the types of their values."""


def read_windows(folder: Path) -> pd.DataFrame:
    """The rows of a ``windows.parquet`` dataset (``store.read_rows``; empty: the window
    rows' columns)."""
    return read_rows(folder, WINDOW_COLUMN_TYPES)


TARGET_METRICS: dict[str, str] = {
    "fridge_ok": "share of windows with the fridge served throughout",
    "fridge_ok_tol": "share of windows with the fridge not served at most tolerance_h h/day",
    "food_ok_usda": "share of windows in which the food stays safe by the USDA rule",
    "food_ok_cdc": "share of windows in which the food stays safe by the CDC rule",
}
"""The shares of the per-size table that a target may compare [-]."""

FOOD: tuple[str, ...] = ("food_safe_usda", "food_safe_cdc")
"""The runs' food verdicts (True, False or None: unknown; ``metrics.run_metrics``)."""

DISTRIBUTIONS: tuple[str, ...] = (
    "fridge_not_served_h_per_day",  # [h/day]
    "fridge_violation_h_per_day",  # [h/day]
    "secondary_not_served_pct",  # [%]
)
"""Window metrics summarised by their median, 90th percentile and maximum."""

_OPERATORS: dict[str, Callable[[float, float], bool]] = {
    ">=": operator.ge, ">": operator.gt, "<=": operator.le, "<": operator.lt,
}

# a tolerance in h/day is compared with a count of steps times the step in h over the days,
# which is not exact in binary (0.25 h/day over 4 days is 6 ten-minute steps: 0.25000000000004)
_TOL_EPS = 1e-9


class TargetError(ValueError):
    """A target expression that cannot be read; the message says what was expected."""


@dataclass(frozen=True)
class Target:
    """``metric op value``: e.g. fridge_ok >= 0.95 (a share [-])."""

    metric: str
    op: str
    value: float

    def holds(self, x: float) -> bool:
        return _OPERATORS[self.op](x, self.value)

    def __str__(self) -> str:
        return f"{self.metric}{self.op}{self.value:g}"


_EXAMPLE = "write METRIC OP NUMBER, e.g. fridge_ok>=0.95"
NUMBER = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"
"""A number as a target writes it (a regular expression): digits, a point, an exponent."""

_NUMBER_RE = re.compile(NUMBER)


def parse_comparison(text: str, rest: str, after: str, metric: str,
                     example: str = _EXAMPLE) -> tuple[str, float]:
    """The comparison and share that end a target ``text``: ``rest``, what follows its metric
    (``after``, named in a message), is ``OP NUMBER`` with OP one of ``>= > <= <`` and
    NUMBER a share of ``metric`` in [0, 1]; a :class:`TargetError` saying what is wrong
    otherwise (a missing or unknown comparison, a missing or malformed number, a percent,
    text after the number)."""
    rest = rest.lstrip()
    op_match = re.match(r"[<>=!]+", rest)
    if op_match is None:
        raise TargetError(f"target {text!r}: expected a comparison (>=, >, <=, <) after "
                          f"{after}; {example}")
    op = op_match.group()
    if op not in _OPERATORS:
        raise TargetError(f"target {text!r}: {op!r} is not a comparison here; use >=, >, <= "
                          "or <")
    number = rest[op_match.end():].strip()
    if not number:
        raise TargetError(f"target {text!r}: expected a number after {op}; {example}")
    if _NUMBER_RE.fullmatch(number) is None:
        suffix = " (one condition only)" if " " in number else ""
        percent = " (a share: write 0.95 for 95 %)" if number.endswith("%") else ""
        raise TargetError(f"target {text!r}: {number!r} is not a number{percent}{suffix}")
    value = float(number)
    if not 0.0 <= value <= 1.0:
        raise TargetError(f"target {text!r}: {metric} is a share in [0, 1], got {number}"
                          + (f" (a share: write {value / 100:g} for {number} %)"
                             if 1.0 < value <= 100.0 else ""))
    return op, value


def parse_target(text: str) -> Target:
    """Read a target such as ``"fridge_ok>=0.95"`` (spaces between the parts allowed).

    Raises :class:`TargetError` on anything else: an unknown metric (naming the closest one
    and all of them), a missing or unknown comparison, a missing or malformed number, a
    number outside [0, 1] (shares, not percent), or text after the number."""
    s = text.strip()
    if not s:
        raise TargetError(f"the target is empty; {_EXAMPLE}")
    name = re.match(r"[A-Za-z_][A-Za-z0-9_]*", s)
    if name is None:
        raise TargetError(f"target {text!r} does not start with a metric name; {_EXAMPLE}")
    metric = name.group()
    if metric not in TARGET_METRICS:
        close = difflib.get_close_matches(metric, TARGET_METRICS, n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise TargetError(f"target {text!r}: unknown metric {metric!r}{hint}; choose one of "
                          f"{', '.join(TARGET_METRICS)}")
    op, value = parse_comparison(text, s[name.end():], metric, metric)
    return Target(metric, op, value)


def size_table(rows: pd.DataFrame, sizes: Sequence[str], controllers: Sequence[str],
               tolerance_h: float) -> list[dict[str, Any]]:
    """One entry per size and controller (sizes in the given order, then controllers), from
    the window rows of the study (columns of ``studies.resilience``): counts, the shares of
    :data:`TARGET_METRICS` [-], median, p90 and max of :data:`DISTRIBUTIONS` and the worst
    window (most hours not served per day, then most violation, then the earliest)."""
    table = []
    for size in sizes:
        for controller in controllers:
            g = rows[(rows["size"] == size) & (rows["controller"] == controller)]
            if len(g):
                table.append(_entry(g, tolerance_h))
    return table


def _entry(g: pd.DataFrame, tolerance_h: float) -> dict[str, Any]:
    first = g.iloc[0]
    ok = g[g["status"] == "ok"]
    n = len(ok)
    entry: dict[str, Any] = {
        "size": str(first["size"]), "panels": int(first["panels"]),
        "strings": int(first["strings"]), "cost_usd": float(first["cost_usd"]),
        "controller": str(first["controller"]), "windows": len(g), "ok": n,
        "errors": len(g) - n,
        "padded_windows": int(g["weather_padded"].fillna(False).astype(bool).sum()),
    }
    if n == 0:
        entry.update(dict.fromkeys(TARGET_METRICS))
        entry["worst"] = None
        return entry
    not_served = ok["fridge_not_served_h_per_day"].to_numpy(dtype=float)
    entry["fridge_ok"] = float(np.mean(not_served == 0.0))
    entry["fridge_ok_tol"] = float(np.mean(not_served <= tolerance_h + _TOL_EPS))
    entry["food_ok_usda"] = float(safe_verdicts(ok, "food_safe_usda").mean())
    entry["food_ok_cdc"] = float(safe_verdicts(ok, "food_safe_cdc").mean())
    for col in DISTRIBUTIONS:
        x = ok[col].to_numpy(dtype=float)
        entry[f"{col}_median"] = float(np.median(x))
        entry[f"{col}_p90"] = float(np.percentile(x, 90))
        entry[f"{col}_max"] = float(np.max(x))
    worst = ok.sort_values(["fridge_not_served_h_per_day", "fridge_violation_h_per_day",
                            "start"], ascending=[False, False, True], kind="stable").iloc[0]
    entry["worst"] = {
        "start": worst["start"], "end": worst["end"],
        **{c: float(worst[c]) for c in DISTRIBUTIONS},
        **{col: bool(safe_verdicts(ok.loc[[worst.name]], col).iloc[0]) for col in FOOD},
    }
    return entry


def safe_verdicts(rows: pd.DataFrame, col: str) -> pd.Series:
    """Each run's food verdict ``col`` (``food_safe_usda``, ``food_safe_cdc``) as 1 where
    it is safe for good and 0 otherwise, over every run of ``rows``: a failed run, a run
    without the verdict (unknown) and a run whose spell was still adding up at its end
    (``food_<rule>_open_at_end``: "safe so far", ``report.tables.food_verdict``) count as
    not safe, so that a share of them never reads safer than the runs are."""
    ok = rows["status"] == "ok"
    verdict = rows[col] if col in rows else pd.Series(None, index=rows.index, dtype=object)
    still_open = rows.get(f"food_{col.removeprefix('food_safe_')}_open_at_end")
    safe = ok & verdict.notna() & verdict.fillna(False).astype(bool)
    if still_open is not None:
        safe &= ~still_open.fillna(True).astype(bool)
    return safe.astype(float)


def unknown_verdicts(rows: pd.DataFrame, col: str) -> int:
    """Runs of ``rows`` without the verdict ``col`` (failed, or none recorded)."""
    known = (rows["status"] == "ok") & (rows[col].notna() if col in rows else False)
    return int(len(rows) - known.sum())


def month_table(rows: pd.DataFrame, sizes: Sequence[str], controllers: Sequence[str]
                ) -> dict[str, dict[str, dict[str, float | None]]]:
    """``{controller: {size: {"1".."12": share served}}}``: the share of the windows starting
    in each month in which the fridge was served throughout [-] (None: no window ran)."""
    ok = rows[rows["status"] == "ok"]
    if ok.empty:  # then no part holds the metrics' columns
        return {c: {s: dict.fromkeys(map(str, range(1, 13))) for s in sizes}
                for c in controllers}
    out: dict[str, dict[str, dict[str, float | None]]] = {}
    for controller in controllers:
        out[controller] = {}
        for size in sizes:
            g = ok[(ok["size"] == size) & (ok["controller"] == controller)]
            served = (g["fridge_not_served_h_per_day"].to_numpy(dtype=float) == 0.0)
            months = g["month"].to_numpy(dtype=int)
            out[controller][size] = {
                str(m): (float(served[months == m].mean()) if (months == m).any() else None)
                for m in range(1, 13)
            }
    return out


def cheapest(table: Sequence[dict[str, Any]], target: Target, controller: str,
             runners_up: int = 3) -> dict[str, Any]:
    """The cheapest size whose ``target.metric`` meets the target with ``controller``, the
    next ``runners_up`` that meet it (by cost [USD], then the better value), the sizes left
    out because a window failed, and, if none meets it, the best one on the grid."""
    entries = [e for e in table if e["controller"] == controller]
    complete = [e for e in entries if e["errors"] == 0 and e[target.metric] is not None]
    meeting = sorted((e for e in complete if target.holds(e[target.metric])),
                     key=lambda e: (e["cost_usd"], -e[target.metric], e["size"]))

    def brief(e: dict[str, Any]) -> dict[str, Any]:
        return {"size": e["size"], "cost_usd": e["cost_usd"], target.metric: e[target.metric]}

    out: dict[str, Any] = {
        "controller": controller,
        "size": meeting[0]["size"] if meeting else None,
        "cost_usd": meeting[0]["cost_usd"] if meeting else None,
        target.metric: meeting[0][target.metric] if meeting else None,
        "runners_up": [brief(e) for e in meeting[1:1 + runners_up]],
        "sizes_with_errors": [e["size"] for e in entries if e not in complete],
    }
    if not meeting and complete:
        out["best_on_grid"] = brief(max(complete, key=lambda e: (e[target.metric],
                                                                 -e["cost_usd"])))
    return out


def cheapest_answer(table: Sequence[dict[str, Any]], target: Target, controller: str,
                    controllers: Sequence[str]) -> dict[str, Any]:
    """:func:`cheapest` for ``controller`` and for every other controller of the study, and
    ``cost_saved_usd``: what the other's (the baseline's, if run) cheapest size costs more
    [USD] (None when either has none; then ``cost_saved_more_than_usd`` bounds it when only
    the other has none: it would need a size dearer than every one on the grid)."""
    answers = {c: cheapest(table, target, c) for c in (controller, *controllers)}
    out: dict[str, Any] = {"target": str(target), "metric": target.metric,
                           "controller": controller, "answers": answers}
    others = [c for c in controllers if c != controller]
    reference = "baseline" if "baseline" in others else (others[0] if others else None)
    out["reference"] = reference
    out["cost_saved_usd"] = None
    if reference is None:
        return out
    mine, theirs = answers[controller]["cost_usd"], answers[reference]["cost_usd"]
    if mine is not None and theirs is not None:
        out["cost_saved_usd"] = theirs - mine
    elif mine is not None:
        dearest = max((e["cost_usd"] for e in table if e["controller"] == reference),
                      default=math.nan)
        out["cost_saved_more_than_usd"] = dearest - mine
    return out
