"""The machine, the versions and the commit a benchmark ran on, and its peak memory."""

from __future__ import annotations

import os
import platform
import re
import resource
import subprocess
import sys
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any


def _version(dist: str) -> str | None:
    try:
        return version(dist)
    except PackageNotFoundError:
        return None


def cbc_version() -> str | None:
    """Version of the CBC binary PuLP ships (from its banner), or None."""
    try:
        import pulp

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            path = pulp.PULP_CBC_CMD().path
        out = subprocess.run([path], input="quit\n", capture_output=True, text=True,
                             timeout=10, check=False).stdout
    except Exception:
        return None
    found = re.search(r"Version:\s*(\S+)", out)
    return found.group(1) if found else None


def environment() -> dict[str, Any]:
    """Commit, machine and versions."""
    here = Path(__file__).resolve().parent

    def git(*args: str) -> str | None:
        try:
            res = subprocess.run(["git", *args], cwd=here, capture_output=True, text=True,
                                 timeout=10, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return res.stdout.strip() if res.returncode == 0 else None

    status = git("status", "--porcelain")
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = None
    import highspy

    try:
        with quiet_stdout():
            h = highspy.Highs()
        highs = f"{h.version()} ({h.githash()})"
    except Exception:
        highs = None
    return {
        "commit": git("rev-parse", "HEAD"),
        "worktree_dirty": None if status is None else bool(status),
        "machine": {
            "cpu_count": os.cpu_count(),
            "cpus_available": affinity,
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
        },
        "versions": {
            "resilient-hems": _version("resilient-hems"),
            "highspy": _version("highspy"),
            "highs": highs,
            "pulp": _version("pulp"),
            "cbc": cbc_version(),
            "numpy": _version("numpy"),
            "scipy": _version("scipy"),
            "pandas": _version("pandas"),
            "numba": _version("numba"),  # runs the kernels where their C extension is not built
            "llvmlite": _version("llvmlite"),
        },
    }


def peak_rss_mb() -> float:
    """Peak resident memory of this process [MB]: on Linux the high-water mark of its own
    address space (``VmHWM``), because ``ru_maxrss`` survives exec and so reports the
    parent's memory at the fork when that was larger (a 200 MB case process started by a
    300 MB benchmark read 303 MB); elsewhere ``ru_maxrss``."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 1024.0


@contextmanager
def quiet_stdout() -> Iterator[None]:
    """Silence fd 1 (HiGHS prints its banner there on creation, before options apply)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
