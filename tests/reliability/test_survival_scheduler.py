"""A study on a real Dask cluster, as the README scales one out: a scheduler and two worker
processes started by hand (`dask scheduler`, `dask worker`), `hems survival --scheduler`;
every worker that holds what the study's tasks share (the year's weather) killed with
SIGKILL while the study runs, and a fresh worker started if none is left. The study ends
(rc 0) with every outage stored once, exactly the rows of a run in one process (issue 21).

Before the shared value was a task's result it was scattered: the cluster's memory manager
keeps one copy of a value no task waits for at the moment, and the copy lost with its
worker failed every task after it (one CI run stored 20 of 21 outages as errors)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import psutil
import pytest
from distributed import Client

from resilient_hems.studies.store import WALL_CLOCK_COLUMNS
from resilient_hems.studies.survival import read_outages

ARGS = ["survival", "--sizes", "A", "--controllers", "baseline", "--max-days", "1",
        "--start-every-h", "432", "--batch", "1", "--flush-s", "0.2"]
"""21 one-day baseline outages, one every 18 days: a few seconds of one core."""

CLI = [sys.executable, "-m", "resilient_hems.cli"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(address: str) -> subprocess.Popen:
    """A single-threaded worker of the scheduler at ``address``, its own process."""
    return subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address,
                             "--nthreads", "1", "--no-nanny", "--no-dashboard",
                             "--death-timeout", "60"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


@pytest.fixture
def cluster():
    """A scheduler and two single-threaded workers, each its own process; yields the
    scheduler's address and the workers' processes (a list a test may add to: every one
    is killed at the end)."""
    address = f"tcp://127.0.0.1:{_free_port()}"
    port = address.rsplit(":", 1)[1]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler",
                                  "--host", "127.0.0.1", "--port", port, "--no-dashboard"],
                                 **quiet)
    workers = [_worker(address) for _ in range(2)]
    try:
        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=60)
        yield address, workers
    finally:
        for proc in (*workers, scheduler):
            proc.kill()
            proc.wait()


def _rows(folder: Path) -> pd.DataFrame:
    rows = read_outages(folder / "outages.parquet")
    rows = rows.drop(columns=[c for c in WALL_CLOCK_COLUMNS if c in rows])
    return rows.sort_values("key").reset_index(drop=True)


def test_a_worker_killed_on_a_real_cluster_loses_no_outage(tmp_path, cluster):
    address, workers = cluster
    alone = tmp_path / "alone"
    subprocess.run([*CLI, *ARGS, "--out", str(alone), "--workers", "0"], check=True,
                   capture_output=True, text=True)

    out = tmp_path / "cluster"
    study = subprocess.Popen([*CLI, *ARGS, "--out", str(out), "--scheduler", address],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        parts = out / "outages.parquet"
        deadline = time.monotonic() + 120
        while not list(parts.glob("part-*.parquet")) and time.monotonic() < deadline:
            assert study.poll() is None, study.stdout.read() if study.stdout else ""
            time.sleep(0.05)
        with Client(address, timeout=30) as probe:
            holders = {a for key, where in probe.who_has().items()
                       if str(key).startswith("survival-shared-") for a in where}
            pids = probe.run(os.getpid)
        assert holders, "the study's shared value is on no worker"
        for address_ in holders:
            victim = psutil.Process(pids[address_])
            assert victim.is_running()
            victim.send_signal(signal.SIGKILL)
        if len(holders) == len(workers):  # none left: the study needs a worker to go on
            workers.append(_worker(address))
        output, _ = study.communicate(timeout=180)
    finally:  # a test that fails or times out leaves no study behind
        if study.poll() is None:
            study.kill()
            study.wait()
    assert study.returncode == 0, output
    assert "Traceback" not in output
    rows = _rows(out)
    assert len(rows) == 21 and rows["key"].is_unique  # every outage once, none lost
    assert (rows["status"] == "ok").all(), rows.loc[rows["status"] != "ok", "error"].unique()
    pd.testing.assert_frame_equal(rows, _rows(alone))
