"""The live service's persistent log: one SQLite file, ``DIR/hems.sqlite``, holding a row per
step (ran or missed), the service's events, its last plan and a little resume state.

Why SQLite in write-ahead-log mode with ``synchronous=FULL``: every write is one
transaction, committed and synced before the call returns, so a service killed at any
instant (``kill -9``, a power cut) loses no step whose append had returned, and a reader
never sees half a step; the next service reopens the file and goes on. Nothing is held in
Python beyond the connection, so a year of steps costs disk, not memory. One lock
serialises the calls, so the MQTT client's thread may log events while the loop appends.

Tables (schema version :data:`SCHEMA_VERSION`, kept in ``PRAGMA user_version``):

* ``steps``: ``time`` (the primary key: one row per step), ``status`` (:data:`RAN` or
  :data:`MISSED`), then one column per :class:`~resilient_hems.sim.record.Col`, in its
  order; a missed step's record columns are NULL (as is a NaN of a step that ran).
* ``events``: ``time``, ``kind``, ``text``, in the order they were logged.
* ``plan``: the last plan saved (JSON), one row.
* ``state``: small resume state, key -> JSON.
* ``meta``: the log's UTC offset.

Times are ISO 8601 text with their UTC offset, all in one fixed offset: the first step's
time fixes it (a scenario's times have one, ``weather.reading``; a zone's name is not
kept) and later ones are converted to it, so an instant has one spelling (the key holds)
and the text's order is the time order. They read back as tz-aware Timestamps in that
offset (an event's or a plan's from before the first step: in UTC).

Steps only go forward: a step time already in the log, or before its last step, is
refused (:class:`ServiceLogError`), never written twice or out of order.

A missed step in :meth:`ServiceLog.frame` is a row of :data:`MISSED_RECORD`: the
schema's unknowns (NaN, flags -1 as a plant without a simulator records them, text
empty), ``step_error`` :data:`MISSED_ERROR` (so the metrics count it among the failed
steps and a reader tells it from a step that ran): nobody decided the step, so its command
is unknown too (``cmd_u_fr`` -1), which ``metrics.fridge_needs`` reads as "the fridge
needed power", and not known to have got it (``plant_fridge_on`` -1): not served. Its
temperatures are NaN, which the food-safety rules count as warm, and its
``plant_fridge_power_available`` -1 counts as without power. A frame
with a missed step is refused by ``metrics.run_metrics`` (``check_schema``: NaN where the
simulator's truth belongs), as is any step of a house without a simulator: it is never
scored as if it had run.

A step's simulation-only columns (``sim.record.SIM_ONLY``) are known only after it, from
a simulated house's truth: :meth:`ServiceLog.complete` writes them into its row, a
missed step's too (the house ran it under its own rule), and a missed row reads back
with them in place of the unknowns; its controller's columns stay unknown.
"""

from __future__ import annotations

import datetime as dt
import json
import sqlite3
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from resilient_hems.sim.record import (
    DTYPES,
    SIM_ONLY,
    UNKNOWN_FLAG,
    Col,
    StepRecord,
    records_frame,
)

FILENAME = "hems.sqlite"
"""The log's file name in the service's state folder."""

SCHEMA_VERSION = 2
"""``PRAGMA user_version`` of a log this module writes; raise it with any change of the
tables (a column of :class:`Col` added or renamed included). 2: the steps gained
``grid_import_wh`` and ``always_on_served_wh``."""

RAN = "ran"
MISSED = "missed"
"""A step's ``status``: it ran (its record is in the row), or it passed without being run."""

MISSED_ERROR = "missed: the service did not run this step"
"""``step_error`` of a missed step in :meth:`ServiceLog.frame`."""

_UNKNOWN = {"float64": float("nan"), "int64": UNKNOWN_FLAG, "string": ""}
MISSED_RECORD: StepRecord = tuple(
    MISSED_ERROR if c is Col.STEP_ERROR else _UNKNOWN[DTYPES[c]] for c in Col)
"""The record a missed step reads back as (module docstring)."""

_SIM_AT = [i for i, c in enumerate(Col) if c in SIM_ONLY]


def _missed(values: Sequence[Any]) -> StepRecord:
    """A missed step's record: :data:`MISSED_RECORD`, with the simulation-only values a
    house's truth completed (:meth:`ServiceLog.complete`)."""
    if all(values[i] is None for i in _SIM_AT):
        return MISSED_RECORD
    out = list(MISSED_RECORD)
    for i in _SIM_AT:
        if values[i] is not None:
            out[i] = values[i]
    return tuple(out)


_SQL_TYPE = {"float64": "REAL", "int64": "INTEGER", "string": "TEXT"}
_STEP_COLUMNS = ["time", "status", *(c.value for c in Col)]
_RECORD_SQL = ", ".join(c.value for c in Col)
_TABLES = {
    "steps": "CREATE TABLE IF NOT EXISTS steps (time TEXT PRIMARY KEY, status TEXT NOT NULL "
             f"CHECK (status IN ('{RAN}', '{MISSED}')), "
             + ", ".join(f"{c.value} {_SQL_TYPE[DTYPES[c]]}" for c in Col) + ")",
    "events": "CREATE TABLE IF NOT EXISTS events (id INTEGER PRIMARY KEY, time TEXT NOT NULL, "
              "kind TEXT NOT NULL, text TEXT NOT NULL)",
    "plan": "CREATE TABLE IF NOT EXISTS plan (id INTEGER PRIMARY KEY CHECK (id = 1), "
            "time TEXT NOT NULL, plan TEXT NOT NULL)",
    "state": "CREATE TABLE IF NOT EXISTS state (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
    "meta": "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
}
_OFFSET_KEY = "utc_offset_s"


class ServiceLogError(ValueError):
    """The service log cannot be used as asked: its file is not a service log of this
    version, or a write would break one row per step in time order. The message is one
    line and names the file."""


class SavedPlan(NamedTuple):
    """The last plan the service saved: the start of the step it was made for, and the
    plan (JSON's types: lists, numbers, text)."""

    time: pd.Timestamp
    plan: dict[str, Any]


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _float_or_none(v: Any) -> float | None:
    return None if v is None else float(v)


def _whole(v: Any) -> int:
    out = int(v)
    if out != v:
        raise ValueError(f"{v!r} is not a whole number")
    return out


def _str_or_none(v: Any) -> str | None:
    return None if v is None else str(v)


_CONVERT: dict[str, Callable[[Any], Any]] = {
    "float64": _float_or_none, "int64": _whole, "string": _str_or_none}


def _sql_record(record: StepRecord) -> list[Any]:
    """``record``'s values as SQLite takes them (numpy scalars are not bound by sqlite3);
    a ValueError naming the column whose value does not fit its type."""
    if len(record) != len(Col):
        raise ValueError(f"a step record has {len(Col)} values, not {len(record)}")
    out = []
    for col, value in zip(Col, record, strict=True):
        try:
            out.append(_CONVERT[DTYPES[col]](value))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"step record column {col.value}: {value!r} is not "
                             f"{DTYPES[col]}") from exc
    return out


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, pd.Timestamp):
        return value.isoformat()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _dumps(value: Any) -> str:
    return json.dumps(value, default=_json_default)


def _check(db: sqlite3.Connection, path: Path) -> None:
    """Refuse a file that is not a service log of this version; create the tables in an
    empty one; switch to WAL and full sync."""
    try:
        version = db.execute("PRAGMA user_version").fetchone()[0]
        tables = sorted(r[0] for r in db.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%'"))
    except sqlite3.DatabaseError as exc:
        raise ServiceLogError(f"{path}: not a SQLite database ({_one_line(exc)})") from None
    if version == 0 and tables:
        raise ServiceLogError(f"{path}: a SQLite database that is not a hems service log "
                              f"(tables {', '.join(tables)})")
    if 0 < version < SCHEMA_VERSION:
        # an older log's rows lack columns of today's record: none can be made up, so the
        # log is not converted (and not touched); a new one starts elsewhere
        raise ServiceLogError(f"{path}: a service log of schema version {version}, older "
                              f"than this version of hems's ({SCHEMA_VERSION}): move it away "
                              "(or use another --state) to start a new log")
    if version not in (0, SCHEMA_VERSION):
        raise ServiceLogError(f"{path}: a service log of schema version {version}; this "
                              f"version of hems reads version {SCHEMA_VERSION}")
    if version == SCHEMA_VERSION:
        columns = [r[1] for r in db.execute("PRAGMA table_info(steps)")]
        if set(_TABLES) - set(tables) or columns != _STEP_COLUMNS:
            raise ServiceLogError(f"{path}: a service log whose tables are not those of "
                                  f"schema version {SCHEMA_VERSION}")
    mode = db.execute("PRAGMA journal_mode = WAL").fetchone()[0]
    if mode != "wal":
        raise ServiceLogError(f"{path}: cannot keep a write-ahead log here (journal_mode "
                              f"stays {mode})")
    db.execute("PRAGMA synchronous = FULL")
    if version == 0:
        db.execute("BEGIN IMMEDIATE")
        for sql in _TABLES.values():
            db.execute(sql)
        db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        db.execute("COMMIT")


def _connect(path: Path, read_only: bool = False) -> sqlite3.Connection:
    """A checked connection (:func:`_check`); ``read_only``: to read a closed log's file,
    never creating one."""
    try:
        if read_only:
            db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True,
                                 isolation_level=None)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            db = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    except (OSError, sqlite3.Error) as exc:
        raise ServiceLogError(f"{path}: cannot open the service log ({_one_line(exc)})"
                              ) from None
    if read_only:
        return db
    try:
        _check(db, path)
    except sqlite3.Error as exc:
        db.close()
        raise ServiceLogError(f"{path}: cannot open the service log ({_one_line(exc)})"
                              ) from None
    except BaseException:
        db.close()
        raise
    return db


class ServiceLog:
    """The service's log in ``directory/hems.sqlite`` (created with the folder if absent;
    module docstring). A :class:`~resilient_hems.sim.record.RunSink` for
    ``sim.loop.run_loop``: :meth:`append` a step's record, :meth:`frame` the run's time
    series. After :meth:`close` the log still reads (:meth:`frame`, :meth:`events`, ...,
    each from the file), as a sink's frame is read after the loop closed it; writes raise.

    Raises :class:`ServiceLogError` when the file is not a service log of this version."""

    def __init__(self, directory: Path | str):
        self.path = Path(directory) / FILENAME
        self._lock = threading.Lock()
        self._db: sqlite3.Connection | None = _connect(self.path)
        row = self._db.execute("SELECT value FROM meta WHERE key = ?", (_OFFSET_KEY,)
                               ).fetchone()
        self._tz = None if row is None else dt.timezone(dt.timedelta(seconds=int(row[0])))

    def __enter__(self) -> ServiceLog:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @contextmanager
    def _writing(self) -> Iterator[sqlite3.Connection]:
        """One committed transaction; nothing of it stays when it raises."""
        with self._lock:
            if self._db is None:
                raise ServiceLogError(f"{self.path}: the service log is closed")
            db, tz = self._db, self._tz
            db.execute("BEGIN IMMEDIATE")
            try:
                yield db
                db.execute("COMMIT")
            except BaseException as exc:
                if db.in_transaction:
                    db.execute("ROLLBACK")
                self._tz = tz
                if isinstance(exc, sqlite3.Error):
                    raise ServiceLogError(f"{self.path}: {_one_line(exc)}") from exc
                raise

    @contextmanager
    def _reading(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            if self._db is not None:
                yield self._db
                return
            db = _connect(self.path, read_only=True)
            try:
                yield db
            except sqlite3.Error as exc:
                raise ServiceLogError(f"{self.path}: {_one_line(exc)}") from exc
            finally:
                db.close()

    def _iso(self, db: sqlite3.Connection, time: pd.Timestamp, step: bool = False) -> str:
        """``time`` as the log spells it: in the log's offset, which the first step's
        time fixes (``step``); an event's or a plan's before any step, in its own."""
        time = pd.Timestamp(time)
        offset = time.utcoffset()
        if offset is None:
            raise ServiceLogError(f"{self.path}: time {time} has no UTC offset")
        if self._tz is None and step:
            self._tz = dt.timezone(offset)
            db.execute("INSERT INTO meta (key, value) VALUES (?, ?)",
                       (_OFFSET_KEY, str(int(offset.total_seconds()))))
        return (time if self._tz is None else time.tz_convert(self._tz)).isoformat()

    def _times(self, texts: Sequence[str]) -> list[pd.Timestamp]:
        """Logged times, in the log's offset (UTC before its first step)."""
        if not texts:
            return []
        utc = pd.to_datetime(texts, format="ISO8601", utc=True)
        return list(utc if self._tz is None else utc.tz_convert(self._tz))

    def _new_steps(self, db: sqlite3.Connection, times: Iterable[pd.Timestamp]) -> list[str]:
        """The texts of ``times``, each after the one before and after the log's last
        step; :class:`ServiceLogError` naming the first that is not."""
        last = db.execute("SELECT MAX(time) FROM steps").fetchone()[0]
        texts = []
        for time in times:
            text = self._iso(db, time, step=True)
            if last is not None and text <= last:
                if text == last or db.execute("SELECT 1 FROM steps WHERE time = ?",
                                              (text,)).fetchone():
                    raise ServiceLogError(f"{self.path}: step {text} is in the log already "
                                          "(one row per step)")
                raise ServiceLogError(f"{self.path}: step {text} is before the log's last "
                                      f"step {last} (steps only go forward)")
            texts.append(last := text)
        return texts

    def append(self, time: pd.Timestamp, record: StepRecord) -> None:
        """Log the step starting at ``time`` that ran, with its record; committed when
        this returns."""
        values = _sql_record(record)
        with self._writing() as db:
            (text,) = self._new_steps(db, [time])
            db.execute(f"INSERT INTO steps (time, status, {_RECORD_SQL}) VALUES "
                       f"(?, ?{', ?' * len(Col)})", (text, RAN, *values))

    def append_missed(self, times: Sequence[pd.Timestamp]) -> None:
        """Log the steps starting at ``times`` (in order) as missed: they passed without
        being run. All or none of them, committed when this returns."""
        with self._writing() as db:
            texts = self._new_steps(db, times)
            db.executemany("INSERT INTO steps (time, status) VALUES (?, ?)",
                           [(text, MISSED) for text in texts])

    def complete(self, time: pd.Timestamp, values: Mapping[str, Any]) -> bool:
        """Fill in the simulation-only columns (``sim.record.SIM_ONLY``, by name) of the
        step starting at ``time`` from ``values``, the outcome that arrives after its row
        was written (a simulated house's ``house/truth``); a missed step's too, since the
        house ran it under its own rule. Columns not in ``values`` stay as they were.
        False when the log has no such step; a ValueError for a column that is not
        simulation-only or a value that does not fit its type."""
        return self.complete_many([(time, values)])[0]

    def complete_many(self, truths: Sequence[tuple[pd.Timestamp, Mapping[str, Any]]]
                      ) -> list[bool]:
        """:meth:`complete` of each of ``truths`` in one transaction (one sync for a
        burst of them, as a restarted service is handed): all or none written; for each,
        whether the log has its step."""
        updates = []
        for time, values in truths:
            cols = [Col(name) for name in values]
            if bad := [c.value for c in cols if c not in SIM_ONLY]:
                raise ValueError(f"not simulation-only columns: {', '.join(bad)}")
            converted = []
            for col in cols:
                try:
                    converted.append(_CONVERT[DTYPES[col]](values[col.value]))
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"step record column {col.value}: "
                                     f"{values[col.value]!r} is not {DTYPES[col]}") from exc
            updates.append((time, cols, converted))
        found = []
        with self._writing() as db:
            for time, cols, converted in updates:
                text = self._iso(db, time)
                if cols:
                    sets = ", ".join(f"{c.value} = ?" for c in cols)
                    done = db.execute(f"UPDATE steps SET {sets} WHERE time = ?",
                                      (*converted, text)).rowcount > 0
                else:
                    done = db.execute("SELECT 1 FROM steps WHERE time = ?",
                                      (text,)).fetchone() is not None
                found.append(done)
        return found

    def close(self) -> None:
        """Close the connection (the file is complete after each write already); again:
        nothing."""
        with self._lock:
            if self._db is not None:
                self._db.close()
                self._db = None

    def last_time(self) -> pd.Timestamp | None:
        """The start of the newest step in the log, ran or missed (None: no step)."""
        with self._reading() as db:
            last = db.execute("SELECT MAX(time) FROM steps").fetchone()[0]
        return None if last is None else self._times([last])[0]

    def frame(self) -> pd.DataFrame:
        """Every step in the log, in time order, as ``records_frame`` gives the same
        records (columns, dtypes, index); a missed step is a row of
        :data:`MISSED_RECORD` (module docstring)."""
        with self._reading() as db:
            texts, rows = [], []
            for text, status, *values in db.execute(
                    f"SELECT time, status, {_RECORD_SQL} FROM steps ORDER BY time"):
                texts.append(text)
                rows.append(_missed(values) if status == MISSED else tuple(values))
        return records_frame(self._times(texts), rows)

    def event(self, time: pd.Timestamp, kind: str, text: str) -> None:
        """Log something that happened (``kind``: e.g. "fallback", "rejected",
        "reconnect"; ``text``: what and why)."""
        with self._writing() as db:
            db.execute("INSERT INTO events (time, kind, text) VALUES (?, ?, ?)",
                       (self._iso(db, time), str(kind), str(text)))

    def events(self) -> pd.DataFrame:
        """The events in the order logged: columns ``time`` (tz-aware), ``kind``, ``text``."""
        with self._reading() as db:
            rows = db.execute("SELECT time, kind, text FROM events ORDER BY id").fetchall()
        times, kinds, texts = zip(*rows, strict=True) if rows else ((), (), ())
        return pd.DataFrame({"time": pd.DatetimeIndex(self._times(list(times))),
                             "kind": pd.array(kinds, dtype="string"),
                             "text": pd.array(texts, dtype="string")})

    def save_plan(self, time: pd.Timestamp, plan: dict[str, Any]) -> None:
        """Keep ``plan`` (arrays, lists, numbers: anything JSON holds once numpy's are
        lists), made at the step starting at ``time``, in place of the last one."""
        body = _dumps(plan)
        with self._writing() as db:
            db.execute("INSERT OR REPLACE INTO plan (id, time, plan) VALUES (1, ?, ?)",
                       (self._iso(db, time), body))

    def last_plan(self) -> SavedPlan | None:
        """The last plan saved (arrays come back as lists), or None."""
        with self._reading() as db:
            row = db.execute("SELECT time, plan FROM plan WHERE id = 1").fetchone()
        return None if row is None else SavedPlan(self._times([row[0]])[0], json.loads(row[1]))

    def state_set(self, key: str, value: Any) -> None:
        """Keep ``value`` (JSON-able) under ``key``, in place of the one before."""
        body = _dumps(value)
        with self._writing() as db:
            db.execute("INSERT OR REPLACE INTO state (key, value) VALUES (?, ?)",
                       (str(key), body))

    def state_get(self, key: str, default: Any = None) -> Any:
        """The value kept under ``key``, or ``default``."""
        with self._reading() as db:
            row = db.execute("SELECT value FROM state WHERE key = ?", (str(key),)).fetchone()
        return default if row is None else json.loads(row[0])
