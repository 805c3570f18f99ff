"""Worker processes that die with the process that started them.

A study run in a terminal can be killed with ``kill -9``; its workers must not live on,
finish their runs and write into the results folder after their parent is gone (a rerun
would then race with them). On Linux each worker asks the kernel, as it starts, to send it
SIGKILL when its parent dies (``prctl(PR_SET_PDEATHSIG)``), and exits at once if the parent
is already gone; elsewhere the workers are only daemonic (they die with a parent that exits
normally).
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
from collections.abc import Callable, Mapping
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing.managers import SyncManager
from typing import Any

Progress = Callable[[int, int], None]

_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Make this process end when its parent does (Linux; a no-op elsewhere)."""
    if not sys.platform.startswith("linux"):
        return
    parent = os.getppid()
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        return
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


def process_pool(workers: int) -> ProcessPoolExecutor:
    """A pool whose workers die with this process. Created from the main thread: the
    kernel's parent-death signal follows the thread that forked the worker."""
    return ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"),
                               initializer=die_with_parent)


def manager() -> SyncManager:
    """A started multiprocessing manager (for queues shared with pool workers) that dies
    with this process; use it as a context manager."""
    m = SyncManager(ctx=mp.get_context("fork"))
    m.start(die_with_parent)
    return m


def run_parallel(fn: Callable[..., Any], jobs: Mapping[str, tuple[Any, ...]], workers: int,
                 bars: Mapping[str, Progress], total: int) -> dict[str, Any]:
    """``fn(*args, progress)`` for every job in ``workers`` processes that die with this one;
    a worker's ``progress(k, n)`` moves the job's bar in ``bars`` (about 100 updates a job
    out of ``total`` steps: a queue put costs about 0.1 ms). The results by job key."""
    with manager() as shared, process_pool(workers) as pool:
        queue = shared.Queue()
        futures = {key: pool.submit(_reporting, fn, key, args, queue, total)
                   for key, args in jobs.items()}
        pending = set(futures.values())
        while pending:
            _, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            while not queue.empty():
                key, k = queue.get()
                if key in bars:
                    bars[key](k, total)
        return {key: f.result() for key, f in futures.items()}


def _reporting(fn: Callable[..., Any], key: str, args: tuple[Any, ...], queue: Any,
               total: int) -> Any:
    every = max(total // 100, 1)

    def report(k: int, n: int) -> None:
        if k % every == 0 or k == n:
            queue.put((key, k))

    return fn(*args, report)
