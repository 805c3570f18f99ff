"""The engine of the studies that run many independent closed-loop runs (``hems
resilience``, ``hems study forecast-error``): tasks run in this process or on Dask, rows
stored as they come, resumable after a kill, interruptible in one line.

A study hands :class:`TaskRunner` a plan (made once the results folder is open): its tasks
and what they share (the weather, read and put on the simulation step once), and a run
function, ``run(task, shared) -> row``, a pure function of its inputs that never raises (a
failure is a row with status ``error``; :func:`task_row` makes the row of either). A task
(:class:`Task`) has a key, a hash of what determines its result, and labels (``meta()``:
the first columns of its row, and all of the row of a task the cluster lost); one that is
not ``runnable`` (its scenario did not validate) is answered in this process, without a
worker. Rows go to the study's Parquet dataset (``store.TaskStore``) as tasks complete:
several rows per part file, each part written under a temporary name and renamed, at least
every ``flush_s`` seconds. A study killed at any moment and rerun with the same command
therefore skips every task already on disk (:func:`done_keys`: a stored failure counts as
done, but for the cluster's own failures, :data:`INFRASTRUCTURE_ERRORS`, and all of them
with ``retry_errors``) and ends with the same rows.

The engine is Dask distributed: a ``LocalCluster`` of ``workers`` single-threaded worker
processes started by the study (or an existing cluster, ``scheduler``, used as it is: it is
connected to first, before the results folder is touched or anything is read, and one that
does not answer within ``connect_timeout_s`` is a :class:`SchedulerError` naming the
address), or, with ``workers = 0``, the same tasks one after another in this process. What
the tasks share goes to the cluster once, as a task's result (so a worker's death cannot
lose it: it is computed again), and each worker fetches it once; tasks of higher
``priority`` (the MPC's, long) are started first, so that both workers stay busy to the
end. The local cluster's workers are children of this process: Dask ends them through a
pipe watched by a Python thread, which cannot run while a task holds the GIL, so each
worker also asks the kernel to kill it when this process dies (``dask_setup`` below,
``studies.workers``).

Interrupted (KeyboardInterrupt: Ctrl-C, or what the command makes of SIGTERM), the study
writes the rows it holds, closes its cluster and raises :class:`StudyInterrupted` saying how
many of its tasks are on disk (:meth:`TaskRunner.interruptible`). The local workers ignore
SIGINT once started (a Ctrl-C reaches the whole process group): they end with the cluster,
and print nothing.

This is what ``studies.resilience`` did with its tasks, moved here unchanged (the tasks'
labels, priority and run function now come from the study) so that both studies share it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
import uuid
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import pandas as pd
import pyarrow as pa

from resilient_hems.config import ScenarioConfig, to_toml
from resilient_hems.control.factory import VARIANTS
from resilient_hems.interrupts import raise_if_pending
from resilient_hems.results import prepare_output_dir, write_atomic
from resilient_hems.studies.store import ROW_TYPES, TaskStore, one_line, read_rows
from resilient_hems.studies.workers import die_with_parent
from resilient_hems.weather import WeatherPadding

if TYPE_CHECKING:
    from distributed import Client

    from resilient_hems.studies.scenario import Scenario

Progress = Callable[[int, int], None]
"""Called with (tasks done, tasks in the study), skipped ones included."""

Notes = Callable[[str], None]
"""Told, in one line, what the study did besides computing (a damaged part set aside)."""


INFRASTRUCTURE_ERRORS = frozenset({"KilledWorker", "CancelledError", "CommClosedError",
                                   "FutureCancelledError"})
"""Failures of the cluster rather than of the task: retried when the study is rerun."""


class SchedulerError(RuntimeError):
    """The Dask scheduler given cannot be used: not an address, or nothing answers there;
    or the study's own local cluster did not start."""


CLUSTER_START_S = 120.0
"""How long a local cluster may take to start [s] (about 2 s on an idle machine; a worker
that never connects would otherwise hold the study, and a test, for ever)."""


class StudyInterrupted(KeyboardInterrupt):
    """The study was interrupted: ``stored`` of its ``total`` tasks are on disk (None: it
    was interrupted before its tasks were listed); the rest run when it is rerun."""

    def __init__(self, stored: int | None, total: int | None):
        super().__init__(stored, total)
        self.stored, self.total = stored, total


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


class Task(Protocol):
    """What the engine needs of a task (picklable: it travels to a worker)."""

    @property
    def key(self) -> str:
        """The task's identity in the store: a hash of what determines its result."""
        ...

    @property
    def runnable(self) -> bool:
        """False: the task is known to fail without running (answered in this process)."""
        ...

    @property
    def priority(self) -> int:
        """Tasks of higher priority start first on a cluster."""
        ...

    def meta(self) -> dict[str, Any]:
        """The task's labels: the first columns of its row (``key`` among them)."""
        ...


def check_variants(names: Sequence[str]) -> None:
    """A ValueError naming the unknown controller variants among ``names`` (or their
    absence) and the known ones."""
    unknown = [c for c in names if c not in VARIANTS]
    if unknown or not names:
        raise ValueError(f"unknown controller(s) {', '.join(unknown) or '(none)'}; "
                         f"choose from {', '.join(VARIANTS)}")


class VariantRunTask:
    """What the studies' tasks share, one scenario run by one controller variant: the
    attributes ``scenario`` (``studies.scenario.Scenario``; None: the layers did not make a
    valid scenario) and ``controller`` (a variant's name) make a task runnable, set its
    priority and give the row its ``scenario_layers`` (the resolution after the study's
    base, whose TOML is the folder's ``config.toml``)."""

    scenario: Scenario | None
    controller: str

    @property
    def runnable(self) -> bool:
        return self.scenario is not None

    @property
    def config(self) -> ScenarioConfig | None:
        """The resolved scenario's configuration (None: not valid)."""
        return None if self.scenario is None else self.scenario.config

    @property
    def priority(self) -> int:
        """The MPC's runs first: long tasks early keep both workers busy to the end."""
        return 0 if VARIANTS[self.controller].kind == "baseline" else 1

    def provenance(self) -> dict[str, str]:
        """The row's ``scenario_layers``: what each layer after the base set (empty for a
        task whose scenario is not valid: its error says why)."""
        return {"scenario_layers": "" if self.scenario is None else self.scenario.layers_json()}


RunTask = Callable[[Any, Any], dict[str, Any]]
"""``run(task, shared) -> row``: module-level (a worker imports it by name), never raises."""


@dataclass(frozen=True)
class Plan:
    """A study's tasks, in order, and what every task is given besides itself (``shared``:
    the weather), sent to the cluster once; ``base``, the scenario every task's
    layers apply on top of (the defaults and the user's TOML), is written as the folder's
    ``config.toml``."""

    tasks: Sequence[Any]
    shared: Any
    base: ScenarioConfig | None = None


@dataclass(frozen=True)
class TaskRows:
    """What a run of a plan gave: the rows on disk of the plan's tasks (one per task, the
    last one of each key), the plan, and how many tasks this invocation ran and found done
    on disk."""

    rows: pd.DataFrame
    plan: Plan
    computed: int
    skipped: int

    def in_plan_order(self) -> pd.DataFrame:
        """The rows in the order of the plan's tasks (the store's is the order they
        finished in)."""
        order = {t.key: i for i, t in enumerate(self.plan.tasks)}
        rows = self.rows.sort_values("key", key=lambda k: k.map(order), kind="stable")
        return rows.reset_index(drop=True)


def dask_setup(worker: object) -> None:
    """Dask preload hook, run in each local worker process as it starts: the worker dies
    with the study even while a task holds the GIL (measured: Dask's own pipe-watching
    thread leaves such a worker running after ``kill -9`` of the study), and ignores SIGINT:
    a Ctrl-C reaches the whole process group, and a worker that took it would print a
    traceback; the study closes the cluster, which ends the workers."""
    die_with_parent()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def error_fields(err: BaseException) -> dict[str, Any]:
    """A failed task's row fields: status ``error``, the exception's type, text and the
    place it was raised (file:line in function)."""
    frames = traceback.extract_tb(err.__traceback__)
    where = f"{frames[-1].filename}:{frames[-1].lineno} in {frames[-1].name}" if frames else None
    return {"status": "error", "error_type": type(err).__name__,
            "error": f"{type(err).__name__}: {err}",
            "error_where": where}


def task_row(meta: Mapping[str, Any], compute: Callable[[], Mapping[str, Any]]
             ) -> dict[str, Any]:
    """A task's row; never raises: ``meta`` (the task's labels), status ``ok`` and what
    ``compute()`` returns (the run's flat metrics), or status ``error`` with the exception
    (:func:`error_fields`). Warnings are kept in the row (``weather_padded``: the window ran
    past the data's end), except deprecations, which say nothing about the run; then the
    wall time [s] and this process's CPU time [s] (on a shared machine the second says what
    a task costs, the first what it took), when and where it finished."""
    t0, c0 = time.perf_counter(), time.process_time()
    row: dict[str, Any] = {**meta, "status": "ok", "error_type": None, "error": None,
                           "error_where": None, "warnings": None, "weather_padded": False}
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            values = compute()
        kept = [w for w in caught if issubclass(w.category, UserWarning)]
        row["weather_padded"] = any(issubclass(w.category, WeatherPadding) for w in kept)
        row["warnings"] = "; ".join(dict.fromkeys(str(w.message) for w in kept)) or None
        row.update(values)
    except Exception as err:
        row.update(error_fields(err))
    row.update(wall_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0,
               finished_at=datetime.now(UTC).isoformat(),
               worker=f"{socket.gethostname()}:{os.getpid()}")
    return row


def done_keys(rows: pd.DataFrame, retry_errors: bool) -> set[str]:
    """The keys of ``rows`` that need not run again: every row but the cluster's own
    failures (:data:`INFRASTRUCTURE_ERRORS`), and but every failure with ``retry_errors``."""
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
    # pipe closes when this process dies (fork would keep them open in the siblings).
    # MALLOC_TRIM_THRESHOLD_ unset: Dask's nanny sets it (65536) for its workers, which
    # makes glibc hand every large DP array back to the system and fault it in afresh: an
    # MPC week cost 12.1 CPU-s in a worker against 4.9 in-process, 5.0 without it
    # (benchmarks/task_overhead.py --worker, BENCHMARKS.md)
    with dask.config.set({"distributed.worker.multiprocessing-method": "spawn",
                          "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
        return LocalCluster(
            n_workers=engine.workers, threads_per_worker=1, processes=True,
            # CRITICAL: a worker whose scheduler closes first as the study ends on a
            # Ctrl-C logs its failed heartbeat as an ERROR with a traceback (seen on a
            # loaded machine); a task's own failure comes back through its future and is
            # stored as an error row, so nothing the user needs is silenced
            dashboard_address=None, silence_logs=logging.CRITICAL, preload=[__name__],
            # a nanny whose worker never connects gives up instead of waiting for ever
            death_timeout=CLUSTER_START_S,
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
signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
os.write(1, b"r")
os.read(0, 1)
os.write(1, b"i" if signal.sigtimedwait({signal.SIGINT}, 0) else b"n")
"""
"""The witness: SIGINT blocked, never handled, so it cannot die of one, and one sent to the
group stays pending in it; asked (a byte on its stdin, or the EOF of its parent's end), it
answers whether one is pending and ends. Asked rather than telling: a SIGINT is pending in
it from the instant it is sent, while a witness that reported by itself could still be
waiting for a CPU when its parent looked (a Ctrl-C lost so in CI, under load)."""


@contextmanager
def _sigint_witness() -> Iterator[Callable[[], bool]]:
    """A child process in this process group, armed before this returns, that records a
    SIGINT sent to the group (a Ctrl-C) while this process ignores it; yields "did one
    come?". Why a process: this one's threads (numpy's, pyarrow's, rich's) would take an
    ignored SIGINT even were it blocked here, and an ignored signal is discarded."""
    proc = subprocess.Popen([sys.executable, "-S", "-I", "-c", _WITNESS],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL)
    assert proc.stdin is not None and proc.stdout is not None
    try:
        armed = proc.stdout.read(1) == b"r"  # else it died: as without a witness

        def witnessed() -> bool:
            """Whether a SIGINT came to the group since the witness was armed; call it
            once, after this process handles SIGINT again."""
            if not armed:
                return False
            try:
                proc.stdin.write(b"?")
                proc.stdin.flush()
            except OSError:  # it died: as without a witness
                return False
            return proc.stdout.read(1) == b"i"

        yield witnessed
    finally:
        proc.kill()
        proc.wait()
        proc.stdin.close()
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
        deadline = time.monotonic() + CLUSTER_START_S
        while (starter.is_alive() and time.monotonic() < deadline
               and len(_spawned_children() - known) < engine.workers):
            time.sleep(0.01)
        signal.signal(signal.SIGINT, hold)
        if witnessed():  # a Ctrl-C to the group while this process ignored it
            hold(signal.SIGINT, None)
    starter.join(max(0.0, deadline - time.monotonic()))
    if starter.is_alive():  # left behind: a daemon thread, it ends with this process
        restore()
        raise SchedulerError(f"the study's local cluster of {engine.workers} worker(s) did "
                             f"not start within {CLUSTER_START_S:g} s; rerun the study (it "
                             "resumes), or start one with dask scheduler and pass "
                             "--scheduler")
    if "error" in started:
        restore()
        raise started["error"]
    with started["cluster"] as cluster:
        restore()
        yield cluster


@contextmanager
def open_client(engine: Engine) -> Iterator[Client]:
    """A client of ``engine``'s cluster: the existing scheduler's (:func:`connect`), left as
    it was when the client closes, or of a local cluster started for it and closed with it
    (``workers`` single-threaded processes)."""
    from distributed import Client

    if engine.scheduler:
        # closing a client of someone else's cluster leaves the cluster as it was
        with connect(engine.scheduler, engine.connect_timeout_s) as client:
            yield client
        return
    quieted: dict[logging.Logger, int] = {}
    try:
        with _local_cluster(engine) as cluster, Client(cluster) as client:
            try:
                yield client
            except BaseException:
                # interrupted (or failed): while the client and then the cluster close, the
                # scheduler of this process logs, CRITICAL with a traceback, every report
                # on the tasks it cannot send to the client gone (seen after a Ctrl-C of a
                # study of 700 tasks: a screen of them); nothing in them is the user's
                for name in _SCHEDULER_LOGGERS:
                    logger = logging.getLogger(name)
                    quieted[logger] = logger.level
                    logger.setLevel(logging.CRITICAL + 1)
                raise
    finally:
        for logger, level in quieted.items():
            logger.setLevel(level)


_SCHEDULER_LOGGERS = ("distributed", "distributed.scheduler", "distributed.batched")
"""The loggers quieted while a local cluster closes after an interrupt."""


def _shared_value(value: Any) -> Any:
    """What a study's tasks share, as the result of a task (:func:`_run_cluster`)."""
    return value


def _run_cluster(tasks: Sequence[Task], run: RunTask, shared: Any, client: Client,
                 store: TaskStore, tick: Callable[[], None], label: str) -> None:
    from distributed import as_completed

    by_key = {f"{label}-{t.key}": t for t in tasks}
    # Once to the cluster instead of once per task (the year is 7.5 MB at 10 min), as the
    # result of a task rather than scattered data: the cluster's memory manager keeps one
    # copy of a value no task waits for at the moment, and a scattered value lost with that
    # worker is lost for good, failing every task after it (seen on a real cluster: 20 of
    # 21); a task's result lost with a worker is computed again on one still alive.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sending large graph")
        remote = client.submit(_shared_value, shared, key=f"{label}-shared-{uuid.uuid4().hex}",
                               pure=False)
    # high priority first: the MPC's long tasks early keep both workers busy to the end
    futures = [client.submit(run, t, remote, key=k, priority=t.priority)
               for k, t in by_key.items()]
    # the client's loop: as_completed looks for a default client otherwise, and a client of
    # someone else's scheduler is not made the default (connect): "No clients found"
    pending = as_completed(futures, loop=client.loop, with_results=True, raise_errors=False)
    del futures  # results are dropped by the cluster as soon as they are taken
    try:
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
                    store.add({**by_key[future.key].meta(), **error_fields(err)})
                tick()
            store.flush_if_due()
    except BaseException:
        # interrupted: the tasks not done are cancelled while this client is connected,
        # so the cluster stops them now rather than as it notices the client gone (a
        # cluster of someone else's included); what the local scheduler still logs while
        # it closes is quieted by open_client
        with contextlib.suppress(Exception):
            client.cancel([*pending.futures, remote], force=True)
        raise


class TaskRunner:
    """Runs a study's tasks into its dataset ``out / store_name`` with ``engine``: each
    task by ``run(task, shared)`` (``label`` names its Dask key, ``label-KEY``), the rows'
    label columns typed by ``column_types`` (default: only the common ones, ``store``);
    ``notes`` is told of damaged parts set aside. Use :meth:`run` inside
    :meth:`interruptible`, which also covers what the study does with the rows after."""

    def __init__(self, out: Path, store_name: str, run: RunTask, engine: Engine | None = None,
                 *, label: str, column_types: Mapping[str, pa.DataType] | None = None,
                 notes: Notes | None = None):
        self.out, self.store = Path(out), Path(out) / store_name
        self.run_task, self.engine, self.label = run, engine or Engine(), label
        self.column_types = dict(ROW_TYPES if column_types is None else column_types)
        self.notes = notes
        self.keys: set[str] | None = None  # the plan's, once it is made

    @contextmanager
    def interruptible(self) -> Iterator[None]:
        """A KeyboardInterrupt inside as :class:`StudyInterrupted`, saying how many of the
        plan's tasks are on disk (the store has written what it held and the cluster is
        closed by then)."""
        try:
            yield
        except StudyInterrupted:
            raise
        except KeyboardInterrupt:
            keys = self.keys
            stored = None if keys is None else len(
                done_keys(read_rows(self.store, self.column_types), self.engine.retry_errors)
                & keys)
            raise StudyInterrupted(stored, None if keys is None else len(keys)) from None

    def run(self, plan: Callable[[], Plan], progress: Progress | None = None) -> TaskRows:
        """Run (or finish) the plan's tasks: an existing scheduler connected to first (a
        wrong address is said before anything is done), then the results folder made ready
        (OutputError if it cannot be), the store opened (StudyLocked if another study
        writes it), and only then ``plan()`` called; the tasks not done on disk run and
        their rows are stored. ``progress(done, total)`` is called once the tasks are listed
        and after each task."""
        engine = self.engine
        with ExitStack() as stack:
            client = stack.enter_context(open_client(engine)) if engine.scheduler else None
            prepare_output_dir(self.out)
            with TaskStore(self.store, engine.batch, engine.flush_s, self.notes,
                           column_types=self.column_types) as store:
                made = plan()
                if made.base is not None:
                    write_atomic(self.out / "config.toml", to_toml(made.base))
                tasks = made.tasks
                self.keys = {t.key for t in tasks}
                done = done_keys(store.read(), engine.retry_errors)
                todo = [t for t in tasks if t.key not in done]
                finished = len(tasks) - len(todo)

                def tick() -> None:
                    nonlocal finished
                    finished += 1
                    if progress is not None:
                        progress(finished, len(tasks))

                if progress is not None:
                    progress(finished, len(tasks))
                runnable = [t for t in todo if t.runnable]
                for t in todo:
                    if not t.runnable:  # no process needed to know it fails
                        store.add(self.run_task(t, made.shared))
                        tick()
                if runnable and engine.workers == 0 and not engine.scheduler:
                    for t in runnable:
                        raise_if_pending()
                        store.add(self.run_task(t, made.shared))
                        tick()
                        store.flush_if_due()
                elif runnable:
                    if client is None:
                        client = stack.enter_context(open_client(engine))
                    _run_cluster(runnable, self.run_task, made.shared, client, store, tick,
                                 self.label)
                store.flush()
                rows = store.read()
        rows = rows[rows["key"].isin(self.keys)].reset_index(drop=True)
        return TaskRows(rows, made, len(todo), len(tasks) - len(todo))
