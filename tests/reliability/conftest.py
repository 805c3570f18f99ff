"""Guards for tests of input that could hang or exhaust memory (a FIFO, /dev/zero): such a
test fails, within seconds, instead of hanging CI or taking the machine's memory."""

from __future__ import annotations

import gzip
import resource
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path

import pytest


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
