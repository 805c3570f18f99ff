"""Guards for tests of input that could hang or exhaust memory (a FIFO, /dev/zero): such a
test fails, within seconds, instead of hanging CI or taking the machine's memory; and what
the tests of killed studies share (processes left alive, a store's rows to compare)."""

from __future__ import annotations

import gzip
import resource
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path

import pandas as pd
import psutil
import pytest

from resilient_hems.studies.store import WALL_CLOCK_COLUMNS, read_rows


@pytest.fixture
def no_hang() -> Callable[[float], AbstractContextManager[None]]:
    """``with no_hang(s):`` raises TimeoutError in a call still blocked after ``s`` seconds
    (SIGALRM interrupts a blocking ``open`` of a FIFO, for instance)."""

    @contextmanager
    def guard(seconds: float = 10.0) -> Iterator[None]:
        def fail(signum: int, frame: object) -> None:
            raise TimeoutError(f"still blocked after {seconds} s")

        previous = signal.signal(signal.SIGALRM, fail)
        signal.setitimer(signal.ITIMER_REAL, seconds)
        try:
            yield
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)

    return guard


@pytest.fixture
def run_hems() -> Callable[..., subprocess.CompletedProcess[str]]:
    """``run_hems(*args, timeout=20, max_memory=None)``: ``hems args`` in a child process,
    killed after ``timeout`` seconds (subprocess.TimeoutExpired fails the test), its address
    space limited to ``max_memory`` bytes if given (a read without end then fails at once
    with MemoryError instead of filling the machine's memory)."""

    def run(*args: str, timeout: float = 20.0, max_memory: int | None = None,
            cwd: str | None = None) -> subprocess.CompletedProcess[str]:
        def limit() -> None:
            if max_memory is not None:
                resource.setrlimit(resource.RLIMIT_AS, (max_memory, max_memory))

        return subprocess.run([sys.executable, "-m", "resilient_hems.cli", *args],
                              capture_output=True, text=True, timeout=timeout,
                              preexec_fn=limit, cwd=cwd, check=False)

    return run


@pytest.fixture
def gzip_bomb() -> Callable[[Path, int], Path]:
    """``gzip_bomb(path, mib)``: a gzip weather file whose text is ``mib`` MiB, about 1000
    times its size: a header and one row repeated (so that a reader without a limit fails
    fast, on the duplicate times, rather than parsing for minutes), written in chunks."""

    def write(path: Path, mib: int) -> Path:
        row = b"2017-09-11T00:00:00-05:00,0,0,20,1\n"
        chunk = row * ((1 << 20) // len(row))
        with gzip.open(path, "wb", compresslevel=9) as f:
            f.write(b"time,ghi,dni,temp_air,wind_speed\n")
            for _ in range(mib):
                f.write(chunk)
        return path

    return write


def _alive(procs: list[psutil.Process]) -> list[psutil.Process]:
    """Those of ``procs`` still running (a zombie has ended; its reaper is gone)."""
    out = []
    for p in procs:
        try:
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                out.append(p)
        except psutil.NoSuchProcess:
            pass
    return out


@pytest.fixture
def still_alive() -> Callable[..., list[psutil.Process]]:
    """``still_alive(procs, within_s=5)``: those of ``procs`` still running after waiting up
    to ``within_s`` seconds for all of them to end."""

    def wait(procs: list[psutil.Process], within_s: float = 5.0) -> list[psutil.Process]:
        deadline = time.monotonic() + within_s
        while _alive(procs) and time.monotonic() < deadline:
            time.sleep(0.02)
        return _alive(procs)

    return wait


@pytest.fixture
def stored_rows() -> Callable[[Path], pd.DataFrame]:
    """``stored_rows(store)``: a study store's rows without the columns that say when and
    where a task ran, in key order, to compare two runs of the same tasks."""

    def read(store: Path) -> pd.DataFrame:
        rows = read_rows(store)
        rows = rows.drop(columns=[c for c in WALL_CLOCK_COLUMNS if c in rows])
        return rows.sort_values("key").reset_index(drop=True)

    return read
