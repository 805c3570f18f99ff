"""Every outage start in a year: outages of ``days`` days starting at local midnight on every
(k-th) day of the weather's year, for a grid of PV + battery sizes and controllers, and what
share of them each size rides through (``resilience_results``).

Each (size, controller, window) is one task: :func:`run_window`, a pure function of its
:class:`WindowTask` and the year's weather (read and put on the simulation step once, and
scattered to the workers, so no task reads a file). A task is keyed by a hash of what
determines its result (:func:`task_key`: the full scenario TOML, the controller, the package
version and a digest of the weather), and its row goes to the Parquet dataset
``DIR/windows.parquet`` as tasks complete: several rows per part file, each part written
under a temporary name and renamed, at least every ``flush_s`` seconds. A study killed at
any moment and rerun with the same command therefore skips every task already on disk and
ends with the same rows. A task that raises is recorded (status ``error``, the exception's
type, text and place) and the study goes on.

The engine is Dask distributed: a ``LocalCluster`` of ``workers`` single-threaded worker
processes started by the study (or an existing cluster, ``scheduler``, used as it is: it is
connected to first, and one that does not answer within ``connect_timeout_s`` is a
:class:`SchedulerError` naming the address), or, with ``workers = 0``, the same tasks one
after another in this process. The local cluster's workers are children of this process:
Dask ends them through a pipe watched by a Python thread, which cannot run while a task
holds the GIL, so each worker also asks the kernel to kill it when this process dies
(``dask_setup`` below, ``studies.workers``).

Interrupted (KeyboardInterrupt: Ctrl-C, or what the command makes of SIGTERM), the study
writes the rows it holds, closes its cluster and raises :class:`StudyInterrupted` saying how
many of its tasks are on disk. The local workers ignore SIGINT once started (a Ctrl-C
reaches the whole process group): they end with the cluster, and print nothing.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib.metadata import version
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from resilient_hems.config import ConfigError, ScenarioConfig, to_toml
from resilient_hems.control.factory import VARIANTS, resolve
from resilient_hems.interrupts import raise_if_pending
from resilient_hems.results import prepare_output_dir, write_json
from resilient_hems.studies.resilience_results import (
    Target,
    WindowStore,
    cheapest_answer,
    month_table,
    one_line,
    read_windows,
    size_table,
)
from resilient_hems.studies.scenario import run_scenario
from resilient_hems.studies.workers import die_with_parent
from resilient_hems.systems import PAPER_SIZES, System
from resilient_hems.weather import (
    BUNDLED_YEAR,
    WeatherPadding,
    infer_step_s,
    read_weather,
    resample_weather,
)

if TYPE_CHECKING:
    from distributed import Client

PACKAGE_VERSION = version("resilient-hems")

Progress = Callable[[int, int], None]
"""Called with (tasks done, tasks in the study), skipped ones included."""

Notes = Callable[[str], None]
"""Told, in one line, what the study did besides computing (a damaged part set aside)."""


INFRASTRUCTURE_ERRORS = frozenset({"KilledWorker", "CancelledError", "CommClosedError",
                                   "FutureCancelledError"})
"""Failures of the cluster rather than of the task: retried when the study is rerun."""


class SchedulerError(RuntimeError):
    """The Dask scheduler given cannot be used: not an address, or nothing answers there."""


class StudyInterrupted(KeyboardInterrupt):
    """The study was interrupted: ``stored`` of its ``total`` tasks are on disk (None: it
    was interrupted before its tasks were listed); the rest run when it is rerun."""

    def __init__(self, stored: int | None, total: int | None):
        super().__init__(stored, total)
        self.stored, self.total = stored, total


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
        unknown = [c for c in self.controllers if c not in VARIANTS]
        if unknown:
            raise ValueError(f"unknown controller(s) {', '.join(unknown)}; choose from "
                             f"{', '.join(VARIANTS)}")
        names = [s.name for s in self.sizes]
        if len(set(names)) != len(names) or not names:
            raise ValueError(f"sizes need distinct names, got {names}")
        if self.every_days < 1 or not self.days > 0 or self.tolerance_h < 0:
            raise ValueError("every_days >= 1, days > 0 and tolerance_h >= 0 are required")


@dataclass(frozen=True)
class Engine:
    """How tasks run: ``workers`` local worker processes (0: in this process), or an
    existing cluster at ``scheduler``; rows go to disk in parts of at most ``batch`` rows, at
    least every ``flush_s`` seconds [s]; ``retry_errors`` reruns tasks recorded as failed;
    a scheduler that does not answer within ``connect_timeout_s`` [s] is an error."""

    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    scheduler: str | None = None
    batch: int = 50
    flush_s: float = 5.0
    retry_errors: bool = False
    connect_timeout_s: float = 5.0


@dataclass(frozen=True)
class WindowTask:
    """One outage window of one size with one controller. ``config`` is the scenario the
    task runs, or None when it could not be built (``invalid`` says why)."""

    key: str
    size: System
    controller: str
    start: str  # ISO 8601 with UTC offset, first step
    end: str  # ISO 8601, the end of the last step
    days: float  # [d]
    config: ScenarioConfig | None
    invalid: str = ""

    def meta(self) -> dict[str, Any]:
        return {
            "key": self.key, "size": self.size.name, "panels": self.size.panels,
            "strings": self.size.strings, "cost_usd": float(self.size.cost_usd),
            "controller": self.controller, "start": self.start, "end": self.end,
            "month": int(self.start[5:7]), "days": float(self.days),
            "package_version": PACKAGE_VERSION,
        }


@dataclass(frozen=True)
class ResilienceResult:
    """The study's summary (as written to summary.json), its rows (one per task of this
    study), and how many tasks this invocation ran and found done on disk."""

    summary: dict[str, Any]
    rows: pd.DataFrame
    computed: int
    skipped: int


def dask_setup(worker: object) -> None:
    """Dask preload hook, run in each local worker process as it starts: the worker dies
    with the study even while a task holds the GIL (measured: Dask's own pipe-watching
    thread leaves such a worker running after ``kill -9`` of the study), and ignores SIGINT:
    a Ctrl-C reaches the whole process group, and a worker that took it would print a
    traceback; the study closes the cluster, which ends the workers."""
    die_with_parent()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def study_base(cfg: ScenarioConfig) -> ScenarioConfig:
    """``cfg`` on the bundled year unless it names its own weather file (the year's missing
    last 15 minutes are held from its last row, with a warning where a window uses them:
    ``weather.validation``; gaps are filled only if the scenario asks)."""
    if cfg.weather.path:
        return cfg
    return cfg.updated(weather={"path": BUNDLED_YEAR})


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
    """Every (size, controller, window) of the study, in that order. A size whose scenario
    fails validation gives tasks with ``config=None`` (recorded as errors, not run); each
    size is put on ``base`` by :meth:`System.apply`, as in ``hems sizing``."""
    tasks = []
    span = pd.Timedelta(days=spec.days)
    for size in spec.sizes:
        try:
            sized: ScenarioConfig | None = size.apply(base)
            invalid = ""
        except ConfigError as err:
            sized, invalid = None, str(err)
        for start in window_starts(weather, spec.every_days):
            cfg = None if sized is None else sized.updated(
                simulation={"start": start.to_pydatetime(), "days": spec.days})
            toml = to_toml(cfg) if cfg is not None else json.dumps(
                {"base": to_toml(base), "size": repr(size), "start": start.isoformat(),
                 "days": spec.days})
            for controller in spec.controllers:
                tasks.append(WindowTask(task_key(toml, controller, weather_digest), size,
                                        controller, start.isoformat(),
                                        (start + span).isoformat(), spec.days, cfg, invalid))
    return tasks


def run_window(task: WindowTask, weather: pd.DataFrame) -> dict[str, Any]:
    """Run one task and return its row: the task's keys, status ``ok`` and the run's flat
    metrics (``run_scenario``), or status ``error`` with the exception; never raises.
    Warnings are kept in the row (``weather_padded``: the window ran past the data's end),
    except deprecations, which say nothing about the run."""
    t0, c0 = time.perf_counter(), time.process_time()
    row: dict[str, Any] = {**task.meta(), "status": "ok", "error_type": None, "error": None,
                           "error_where": None, "warnings": None, "weather_padded": False}
    try:
        if task.config is None:
            raise ConfigError(task.invalid)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = run_scenario(resolve(task.config, task.controller), weather)
        kept = [w for w in caught if issubclass(w.category, UserWarning)]
        row["weather_padded"] = any(issubclass(w.category, WeatherPadding) for w in kept)
        row["warnings"] = "; ".join(dict.fromkeys(str(w.message) for w in kept)) or None
        row.update(result.metrics)
    except Exception as err:
        row.update(_error_fields(err))
    # wall time [s] and this process's CPU time [s]: on a shared machine the second says
    # what a task costs, the first what it took
    row.update(wall_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0,
               finished_at=datetime.now(UTC).isoformat(),
               worker=f"{socket.gethostname()}:{os.getpid()}")
    return row


def _error_fields(err: BaseException) -> dict[str, Any]:
    frames = traceback.extract_tb(err.__traceback__)
    where = f"{frames[-1].filename}:{frames[-1].lineno} in {frames[-1].name}" if frames else None
    return {"status": "error", "error_type": type(err).__name__,
            "error": f"{type(err).__name__}: {err}",
            "error_where": where}


def _done_keys(rows: pd.DataFrame, retry_errors: bool) -> set[str]:
    if rows.empty:
        return set()
    failed = rows["status"] != "ok"
    retry = failed & (rows["error_type"].isin(INFRASTRUCTURE_ERRORS) | retry_errors)
    return set(rows.loc[~retry, "key"])


def connect(address: str, timeout_s: float = 5.0) -> Client:
    """A client of the existing scheduler at ``address``, or a :class:`SchedulerError`
    naming it: not an address, or nothing answers there within ``timeout_s`` [s]."""
    from distributed import Client
    from distributed.comm.addressing import get_address_host_port, parse_address

    try:
        # checked here: a client given a malformed address hangs on at exit (Client.__del__)
        if parse_address(address)[0] in ("tcp", "tls", "ws", "wss"):
            get_address_host_port(address)
        return Client(address, timeout=timeout_s, set_as_default=False)
    except ValueError as err:
        raise SchedulerError(f"--scheduler {address!r} is not a Dask scheduler address "
                             f"({err}); write it as tcp://HOST:PORT") from None
    except (OSError, TimeoutError) as err:
        reason = "" if "Timed out" in str(err) else f" ({one_line(str(err))})"
        raise SchedulerError(f"--scheduler {address}: no Dask scheduler answers there within "
                             f"{timeout_s:g} s{reason}; start one (dask scheduler) or check "
                             "the address") from None


def _new_cluster(engine: Engine) -> Any:
    import dask
    from distributed import LocalCluster

    # spawn: a worker inherits no pipe end of its siblings, so each one's "parent alive"
    # pipe closes when this process dies (fork would keep them open in the siblings)
    with dask.config.set({"distributed.worker.multiprocessing-method": "spawn"}):
        return LocalCluster(
            n_workers=engine.workers, threads_per_worker=1, processes=True,
            # CRITICAL: a worker whose scheduler closes first as the study ends on a
            # Ctrl-C logs its failed heartbeat as an ERROR with a traceback (seen on a
            # loaded machine); a task's own failure comes back through its future and is
            # stored as an error row, so nothing the user needs is silenced
            dashboard_address=None, silence_logs=logging.CRITICAL, preload=[__name__],
            # the scheduler's HTTP endpoint on a free local port: 8787 may be taken
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
        )


def _spawned_children() -> set[int]:
    """The processes this one has started with multiprocessing's spawn, once they run it."""
    import psutil

    pids = set()
    for child in psutil.Process().children():
        try:
            if "--multiprocessing-fork" in child.cmdline():
                pids.add(child.pid)
        except psutil.Error:
            pass
    return pids


_WITNESS = """
import os, signal
parent = os.getppid()
signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
os.write(1, b"r")
while os.getppid() == parent:
    if signal.sigtimedwait({signal.SIGINT}, 0.1):
        os.write(1, b"i")
        break
"""
"""The witness: SIGINT blocked and waited for, never handled, so it cannot die of one; it
ends within 0.1 s of its parent (killed or not)."""


@contextmanager
def _sigint_witness() -> Iterator[Callable[[], bool]]:
    """A child process in this process group, armed before this returns, that records a
    SIGINT sent to the group (a Ctrl-C) while this process ignores it; yields "did one
    come?". Why a process: this one's threads (numpy's, pyarrow's, rich's) would take an
    ignored SIGINT even were it blocked here, and an ignored signal is discarded."""
    proc = subprocess.Popen([sys.executable, "-S", "-I", "-c", _WITNESS],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL)
    assert proc.stdout is not None
    try:
        armed = proc.stdout.read(1) == b"r"  # else it died: as without a witness

        def witnessed() -> bool:
            return armed and bool(select.select([proc.stdout], [], [], 0)[0]) and (
                proc.stdout.read(1) == b"i")

        yield witnessed
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()


@contextmanager
def _local_cluster(engine: Engine) -> Iterator[Any]:
    """The study's own cluster, started so that a Ctrl-C, which reaches the whole process
    group, does not end a worker with a traceback: the workers are started with SIGINT
    ignored (a disposition they keep through exec, so Python installs no handler; the
    preload ignores it in one the nanny restarts) and end when the cluster closes. So this
    process ignores SIGINT too until its workers run (about a second), and a witness
    process in its process group (:func:`_sigint_witness`) sees a Ctrl-C of that second for
    it; that one, a SIGTERM, or a SIGINT after that second, while the cluster completes its
    start, is held back and delivered once it has (an interrupt in the middle of the start
    would leave the cluster half made). Only a SIGINT sent to this process alone in that
    second is lost."""
    if threading.current_thread() is not threading.main_thread():
        with _new_cluster(engine) as cluster:
            yield cluster
        return
    held: list[int] = []
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    before = {s: h for s, h in before.items() if h is not None}  # None: not set from Python
    started: dict[str, Any] = {}

    def start() -> None:
        try:
            started["cluster"] = _new_cluster(engine)
        except BaseException as err:
            started["error"] = err

    def hold(signum: int, _frame: object) -> None:
        held.append(signum)

    def restore() -> None:
        for s, handler in before.items():
            signal.signal(s, handler)
        for signum in dict.fromkeys(held):  # now to the handler before
            signal.raise_signal(signum)

    known = _spawned_children()
    starter = threading.Thread(target=start, name="start the study's cluster", daemon=True)
    signal.signal(signal.SIGTERM, hold)
    with _sigint_witness() as witnessed:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        starter.start()
        deadline = time.monotonic() + 60.0
        while (starter.is_alive() and time.monotonic() < deadline
               and len(_spawned_children() - known) < engine.workers):
            time.sleep(0.01)
        signal.signal(signal.SIGINT, hold)
        if witnessed():  # a Ctrl-C to the group while this process ignored it
            hold(signal.SIGINT, None)
    starter.join()
    if "error" in started:
        restore()
        raise started["error"]
    with started["cluster"] as cluster:
        restore()
        yield cluster


@contextmanager
def _client(engine: Engine) -> Iterator[Client]:
    from distributed import Client

    if engine.scheduler:
        # closing a client of someone else's cluster leaves the cluster as it was
        with connect(engine.scheduler, engine.connect_timeout_s) as client:
            yield client
        return
    with _local_cluster(engine) as cluster, Client(cluster) as client:
        yield client


def _run_cluster(tasks: Sequence[WindowTask], weather: pd.DataFrame, client: Client,
                 store: WindowStore, tick: Callable[[], None]) -> None:
    from distributed import as_completed

    by_key = {f"resilience-{t.key}": t for t in tasks}
    # one copy per worker instead of one per task: the year is 7.5 MB at 10 min
    shared = client.scatter(weather, broadcast=True, hash=False)
    # the MPC's windows first: long tasks early keep both workers busy to the end
    futures = [client.submit(run_window, t, shared, key=k,
                             priority=0 if VARIANTS[t.controller].kind == "baseline" else 1)
               for k, t in by_key.items()]
    pending = as_completed(futures, with_results=True, raise_errors=False)
    del futures  # results are dropped by the cluster as soon as they are taken
    while not pending.is_empty():
        raise_if_pending()
        if not pending.has_ready():
            time.sleep(0.05)
            store.flush_if_due()
            continue
        for future, result in pending.next_batch(block=False):
            if isinstance(result, dict):
                store.add(result)
            else:  # the cluster lost the task: a worker died, it was cancelled
                err = result[1] if future.status == "error" else RuntimeError(
                    f"task {future.status}")
                store.add({**by_key[future.key].meta(), **_error_fields(err)})
            tick()
        store.flush_if_due()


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
    ``notes`` is told of damaged parts set aside (``WindowStore``). Raises OutputError for
    an ``out`` that cannot be a folder, :class:`SchedulerError` for a scheduler that cannot
    be used (before anything is read), :class:`StudyInterrupted` on a KeyboardInterrupt."""
    engine = engine or Engine()
    t0 = time.perf_counter()
    keys: set[str] | None = None
    try:
        with ExitStack() as stack:
            # an existing scheduler first: a wrong address is said before anything is done
            client = stack.enter_context(_client(engine)) if engine.scheduler else None
            prepare_output_dir(out)
            with WindowStore(out / "windows.parquet", engine.batch, engine.flush_s,
                             notes) as store:
                base = study_base(spec.base)
                weather = load_weather(base) if weather is None else weather
                tasks = make_tasks(spec, base, weather, weather_sha256(weather))
                keys = {t.key for t in tasks}
                done = _done_keys(store.read(), engine.retry_errors)
                todo = [t for t in tasks if t.key not in done]
                finished = len(tasks) - len(todo)

                def tick() -> None:
                    nonlocal finished
                    finished += 1
                    if progress is not None:
                        progress(finished, len(tasks))

                if progress is not None:
                    progress(finished, len(tasks))
                runnable = [t for t in todo if t.config is not None]
                for t in todo:
                    if t.config is None:  # no process needed to know it fails
                        store.add(run_window(t, weather))
                        tick()
                if runnable and engine.workers == 0 and not engine.scheduler:
                    for t in runnable:
                        raise_if_pending()
                        store.add(run_window(t, weather))
                        tick()
                        store.flush_if_due()
                elif runnable:
                    if client is None:
                        client = stack.enter_context(_client(engine))
                    _run_cluster(runnable, weather, client, store, tick)
                store.flush()
                rows = store.read()
        rows = rows[rows["key"].isin(keys)].reset_index(drop=True)
        summary = _summary(spec, base, rows, len(tasks), len(todo), time.perf_counter() - t0,
                           weather)
        if target is not None:
            summary["cheapest"] = cheapest_answer(summary["sizes"], target,
                                                  target_controller, spec.controllers)
        write_json(out / "summary.json", summary)
        from resilient_hems.report.resilience_figures import resilience_figures

        by_cost = sorted(spec.sizes, key=lambda s: (s.cost_usd, s.name))
        resilience_figures(out, summary["sizes"], summary["by_month"],
                           [s.name for s in by_cost], list(spec.controllers))
    except StudyInterrupted:
        raise
    except KeyboardInterrupt:
        # the store has written what it held and the cluster is closed: say what is on disk
        stored = None if keys is None else len(
            _done_keys(read_windows(out / "windows.parquet"), engine.retry_errors) & keys)
        raise StudyInterrupted(stored, None if keys is None else len(keys)) from None
    return ResilienceResult(summary, rows, len(todo), len(tasks) - len(todo))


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
