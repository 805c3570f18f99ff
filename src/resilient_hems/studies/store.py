"""The rows of a study of many tasks on disk (``studies.engine``): a Parquet dataset of part
files, one row per task, that survives a kill at any moment and reads back as one table.

:class:`TaskStore` is the dataset a study writes (``windows.parquet`` of ``hems resilience``,
``forecast_error.parquet`` of ``hems study forecast-error``); :func:`read_rows` reads one.
Each study gives the types of its own label columns (``column_types``) so that every part
agrees on them; the columns every row has (:data:`ROW_TYPES`) are typed here.
"""

from __future__ import annotations

import fcntl
import os
import time
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from resilient_hems.results import OutputError, writing

WALL_CLOCK_COLUMNS: tuple[str, ...] = (
    "wall_s", "cpu_s", "finished_at", "worker", "solve_time_s_median", "solve_time_s_p95",
    "solve_time_s_p99", "solve_time_s_max", "solve_time_s_mean",
)
"""Columns of a row that depend on when and where it ran, not on its inputs."""

ROW_TYPES: dict[str, pa.DataType] = {
    "key": pa.string(), "status": pa.string(), "error_type": pa.string(),
    "error": pa.string(), "error_where": pa.string(), "warnings": pa.string(),
    "weather_padded": pa.bool_(), "package_version": pa.string(), "wall_s": pa.float64(),
    "cpu_s": pa.float64(), "finished_at": pa.string(), "worker": pa.string(),
    "scenario_layers": pa.string(),
}
"""The columns of every study's row (``engine``), typed so that every part agrees on them
(a part whose rows all passed would otherwise store the empty ``error`` column as type
null); a study's labels and the run's metrics follow them."""

NULLABLE_METRIC_TYPES: dict[str, pa.DataType] = {
    "food_unsafe_since_usda": pa.string(), "food_unsafe_since_cdc": pa.string(),
}
"""The run's metrics (``metrics.run_metrics``) that are None in a run where nothing failed
(``food_safety``: when the rule failed, ISO 8601). A part whose runs all kept the food safe
would otherwise store them as type null, which pyarrow's dataset reader (plain
``pandas.read_parquet`` of the folder) cannot cast to the string of another part. The other
metrics always have a value, so the first row's type is the column's."""


def study_row_types(labels: Mapping[str, pa.DataType]) -> dict[str, pa.DataType]:
    """The types of a study's rows: its ``labels`` (``key`` first), then :data:`ROW_TYPES`'
    columns and :data:`NULLABLE_METRIC_TYPES`; the other metrics take the types of their
    values."""
    return {"key": pa.string(), **labels, **{c: t for c, t in ROW_TYPES.items() if c != "key"},
            **NULLABLE_METRIC_TYPES}


DAMAGED_SUFFIX = ".damaged"
"""Appended to the name of a part that cannot be read: set aside, out of the dataset."""


class StudyLocked(RuntimeError):
    """Another study holds the results folder."""


def one_line(text: str, limit: int = 120) -> str:
    """``text`` on one line, at most ``limit`` characters."""
    line = " ".join(text.split())
    return line if len(line) <= limit else line[:limit - 3] + "..."


class TaskStore:
    """The dataset ``folder``: part files ``part-NNNNNN-*.parquet``, each complete on disk,
    and an exclusive lock beside it for the study writing it (so two studies never
    interleave parts into one folder; the kernel drops it when the study dies). Rows are
    held until ``batch`` of them are, or ``flush_s`` seconds [s] have passed at a
    :meth:`flush_if_due`; a part is written under a temporary name, synced and renamed.
    ``column_types`` types the columns it names (default :data:`ROW_TYPES`); the others
    take the types of their values.

    Opening the store reads every part through: one that does not read back (truncated,
    empty or overwritten, as a crash of the machine or a full disk can leave it) is renamed
    ``part-...parquet.damaged``, ``notes`` is told in one line, and its tasks count as not
    done, so the study computes them again."""

    def __init__(self, folder: Path, batch: int = 50, flush_s: float = 5.0,
                 notes: Callable[[str], None] | None = None, *,
                 column_types: Mapping[str, pa.DataType] | None = None):
        self.folder, self.batch, self.flush_s = Path(folder), max(1, batch), flush_s
        self.column_types = dict(ROW_TYPES if column_types is None else column_types)
        self._notes = notes or (lambda _text: None)
        self._rows: list[dict[str, Any]] = []
        self._since = time.monotonic()
        self._lock_fd: int | None = None
        self._seq = 0

    def __enter__(self) -> TaskStore:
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
        return read_rows(self.folder, self.column_types)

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
                pq.write_table(arrow_table(self._rows, self.column_types), tmp)
                with open(tmp, "rb") as fh:  # durable before it takes its final name
                    os.fsync(fh.fileno())
                os.replace(tmp, self.folder / name)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        self._seq += 1
        self._rows = []


def arrow_table(rows: list[dict[str, Any]],
                column_types: Mapping[str, pa.DataType] = ROW_TYPES) -> pa.Table:
    """``rows`` as one table: every key of any row a column (null where a row lacks it),
    typed by ``column_types`` where it names the column."""
    columns = list(dict.fromkeys(k for r in rows for k in r))
    return pa.table({c: pa.array([r.get(c) for r in rows], type=column_types.get(c))
                     for c in columns})


def read_rows(folder: Path, column_types: Mapping[str, pa.DataType] = ROW_TYPES
              ) -> pd.DataFrame:
    """The rows of a dataset (see :meth:`TaskStore.read`); with no part, an empty table of
    the ``column_types`` columns. Parts may differ in columns (a part of failed tasks has no
    metrics) and in the type of a column that was empty in one of them; they are unified
    (missing values are null)."""
    parts = sorted(Path(folder).glob("part-*.parquet"))
    if not parts:
        return pd.DataFrame({c: pd.Series(dtype=object) for c in column_types})
    table = pa.concat_tables([pq.read_table(p) for p in parts], promote_options="permissive")
    rows = table.to_pandas()
    return rows.drop_duplicates("key", keep="last").reset_index(drop=True)
