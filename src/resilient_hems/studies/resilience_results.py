"""The results of a year of outage windows (``studies.resilience``): the rows on disk (the
Parquet dataset ``windows.parquet``, one row per task, :class:`WindowStore`), what they say
per size and controller (the table of ``summary.json``) and by start month (the heat map),
and the cheapest size meeting a target.

A window counts as *served* when the fridge got power every time it needed it
(``fridge_not_served_h_per_day == 0``), as served *within tolerance* when it went without for
at most ``tolerance_h`` hours per day, and as *food safe* by the run's USDA and CDC verdicts
(``food_safety``). Shares are over the windows that ran (status ``ok``); a size with a failed
window is reported with its error count and is never chosen as the cheapest.

Targets are one comparison, ``METRIC OP NUMBER`` (``fridge_ok>=0.95``): a share of the
table (:data:`TARGET_METRICS`), one of ``>= > <= <``, and a share in [0, 1].
"""

from __future__ import annotations

import difflib
import fcntl
import math
import operator
import os
import re
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from resilient_hems.results import OutputError, writing

WALL_CLOCK_COLUMNS: tuple[str, ...] = (
    "wall_s", "cpu_s", "finished_at", "worker", "solve_time_s_median", "solve_time_s_p95",
    "solve_time_s_p99", "solve_time_s_max", "solve_time_s_mean",
)
"""Columns of a row that depend on when and where it ran, not on its inputs."""

_COLUMN_TYPES: dict[str, pa.DataType] = {
    "key": pa.string(), "size": pa.string(), "panels": pa.int64(), "strings": pa.int64(),
    "cost_usd": pa.float64(), "controller": pa.string(), "start": pa.string(),
    "end": pa.string(), "month": pa.int64(), "days": pa.float64(), "status": pa.string(),
    "error_type": pa.string(), "error": pa.string(), "error_where": pa.string(),
    "warnings": pa.string(), "weather_padded": pa.bool_(), "package_version": pa.string(),
    "wall_s": pa.float64(), "cpu_s": pa.float64(), "finished_at": pa.string(),
    "worker": pa.string(),
}
"""The row's own columns, typed so that every part agrees on them (a part whose rows all
passed would otherwise store the empty ``error`` column as type null); the run's metrics
follow them with the types of their values."""


class StudyLocked(RuntimeError):
    """Another study holds the results folder."""


DAMAGED_SUFFIX = ".damaged"
"""Appended to the name of a part that cannot be read: set aside, out of the dataset."""


class WindowStore:
    """The dataset ``folder`` (``windows.parquet``): part files ``part-NNNNNN-*.parquet``,
    each complete on disk, and an exclusive lock beside it for the study writing it (so two
    studies never interleave parts into one folder; the kernel drops it when the study
    dies).

    Opening the store reads every part through: one that does not read back (truncated,
    empty or overwritten, as a crash of the machine or a full disk can leave it) is renamed
    ``part-...parquet.damaged``, ``notes`` is told in one line, and its tasks count as not
    done, so the study computes them again."""

    def __init__(self, folder: Path, batch: int = 50, flush_s: float = 5.0,
                 notes: Callable[[str], None] | None = None):
        self.folder, self.batch, self.flush_s = Path(folder), max(1, batch), flush_s
        self._notes = notes or (lambda _text: None)
        self._rows: list[dict[str, Any]] = []
        self._since = time.monotonic()
        self._lock_fd: int | None = None
        self._seq = 0

    def __enter__(self) -> WindowStore:
        if self.folder.exists() and not self.folder.is_dir():
            raise OutputError(f"{self.folder}: is a file, not the study's results folder; "
                              "move it away or choose another --out")
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.folder.with_name(f".{self.folder.name}.lock"),
                     os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise StudyLocked(f"another study is writing {self.folder}; wait for it to end "
                               "or use another --out") from None
        self._lock_fd = fd
        for tmp in self.folder.glob(".part-*.tmp"):  # a write cut short by a kill
            tmp.unlink(missing_ok=True)
        for part in self._parts():
            self._set_aside_if_damaged(part)
        parts = self._parts()
        self._seq = 1 + max((int(p.name.split("-")[1]) for p in parts), default=-1)
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.flush()
        finally:
            if self._lock_fd is not None:
                os.close(self._lock_fd)
                self._lock_fd = None

    def _parts(self) -> list[Path]:
        return sorted(self.folder.glob("part-*.parquet"))

    def _set_aside_if_damaged(self, part: Path) -> None:
        try:
            schema = pq.read_table(part).schema
            why = "" if {"key", "status"} <= set(schema.names) else "no key or status column"
        except (pa.ArrowException, OSError) as err:
            text = str(err).split(f"'{part}': ", 1)[-1]  # the note names the part already
            why = f"{type(err).__name__}: {text}" if part.stat().st_size else "an empty file"
        if not why:
            return
        aside = part.with_name(part.name + DAMAGED_SUFFIX)
        os.replace(part, aside)
        self._notes(f"{part} does not read back ({one_line(why)}); set aside as "
                    f"{aside.name}, its tasks are computed again")

    def read(self) -> pd.DataFrame:
        """Every row on disk, the last one of each key (a retried task supersedes its
        failure), in the order the parts were written."""
        return read_windows(self.folder)

    def add(self, row: dict[str, Any]) -> None:
        self._rows.append(row)
        if len(self._rows) >= self.batch:
            self.flush()

    def flush_if_due(self) -> None:
        if self._rows and time.monotonic() - self._since >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        self._since = time.monotonic()
        if not self._rows:
            return
        name = f"part-{self._seq:06d}-{uuid.uuid4().hex[:8]}.parquet"
        tmp = self.folder / f".{name}.tmp"
        try:
            with writing(self.folder / name):  # a full disk names the part, in one line
                pq.write_table(_arrow_table(self._rows), tmp)
                with open(tmp, "rb") as fh:  # durable before it takes its final name
                    os.fsync(fh.fileno())
                os.replace(tmp, self.folder / name)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        self._seq += 1
        self._rows = []


def one_line(text: str, limit: int = 120) -> str:
    """``text`` on one line, at most ``limit`` characters."""
    line = " ".join(text.split())
    return line if len(line) <= limit else line[:limit - 3] + "..."


def _arrow_table(rows: list[dict[str, Any]]) -> pa.Table:
    columns = list(dict.fromkeys(k for r in rows for k in r))
    return pa.table({c: pa.array([r.get(c) for r in rows], type=_COLUMN_TYPES.get(c))
                     for c in columns})


def read_windows(folder: Path) -> pd.DataFrame:
    """The rows of a ``windows.parquet`` dataset (see :class:`WindowStore.read`). Parts may
    differ in columns (a part of failed tasks has no metrics) and in the type of a column
    that was empty in one of them; they are unified (missing values are null)."""
    parts = sorted(Path(folder).glob("part-*.parquet"))
    if not parts:
        return pd.DataFrame({c: pd.Series(dtype=object) for c in _COLUMN_TYPES})
    table = pa.concat_tables([pq.read_table(p) for p in parts], promote_options="permissive")
    rows = table.to_pandas()
    return rows.drop_duplicates("key", keep="last").reset_index(drop=True)



TARGET_METRICS: dict[str, str] = {
    "fridge_ok": "share of windows with the fridge served throughout",
    "fridge_ok_tol": "share of windows with the fridge not served at most tolerance_h h/day",
    "food_ok_usda": "share of windows in which the food stays safe by the USDA rule",
    "food_ok_cdc": "share of windows in which the food stays safe by the CDC rule",
}
"""The shares of the per-size table that a target may compare [-]."""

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
_NUMBER_RE = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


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
    rest = s[name.end():].lstrip()
    op_match = re.match(r"[<>=!]+", rest)
    if op_match is None:
        raise TargetError(f"target {text!r}: expected a comparison (>=, >, <=, <) after "
                          f"{metric}; {_EXAMPLE}")
    op = op_match.group()
    if op not in _OPERATORS:
        raise TargetError(f"target {text!r}: {op!r} is not a comparison here; use >=, >, <= "
                          "or <")
    number = rest[op_match.end():].strip()
    if not number:
        raise TargetError(f"target {text!r}: expected a number after {op}; {_EXAMPLE}")
    if _NUMBER_RE.fullmatch(number) is None:
        suffix = " (one condition only)" if " " in number else ""
        percent = " (a share: write 0.95 for 95 %)" if number.endswith("%") else ""
        raise TargetError(f"target {text!r}: {number!r} is not a number{percent}{suffix}")
    value = float(number)
    if not 0.0 <= value <= 1.0:
        raise TargetError(f"target {text!r}: {metric} is a share in [0, 1], got {number}"
                          + (f" (a share: write {value / 100:g} for {number} %)"
                             if 1.0 < value <= 100.0 else ""))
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
    entry["food_ok_usda"] = float(ok["food_safe_usda"].astype(bool).mean())
    entry["food_ok_cdc"] = float(ok["food_safe_cdc"].astype(bool).mean())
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
        "food_safe_usda": bool(worst["food_safe_usda"]),
        "food_safe_cdc": bool(worst["food_safe_cdc"]),
    }
    return entry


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
