"""A study on a real Dask cluster, as the README scales one out: a scheduler and two worker
processes started by hand (`dask scheduler`, `dask worker`), `hems survival --scheduler`;
one worker killed with SIGKILL while it works. The study ends (rc 0) with every outage
stored once: the lost worker's tasks run on the other one, or, where the cluster reports
them lost, as error rows that the same command with --retry-errors runs again; then the rows
are exactly those of a run in one process (issue 21)."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
import warnings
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


@pytest.fixture
def cluster():
    """A scheduler and two single-threaded workers, each its own process; yields the
    scheduler's address and the workers' processes."""
    address = f"tcp://127.0.0.1:{_free_port()}"
    port = address.rsplit(":", 1)[1]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler",
                                  "--host", "127.0.0.1", "--port", port, "--no-dashboard"],
                                 **quiet)
    workers = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address,
                                 "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                 "--death-timeout", "60"], **quiet)
               for _ in range(2)]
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
    parts = out / "outages.parquet"
    deadline = time.monotonic() + 120
    while not list(parts.glob("part-*.parquet")) and time.monotonic() < deadline:
        assert study.poll() is None, study.stdout.read() if study.stdout else ""
        time.sleep(0.05)
    victim = psutil.Process(workers[0].pid)
    assert victim.is_running()
    victim.send_signal(signal.SIGKILL)
    output, _ = study.communicate(timeout=180)
    assert study.returncode == 0, output
    assert "Traceback" not in output
    rows = _rows(out)
    assert len(rows) == 21 and rows["key"].is_unique  # every outage once, none lost
    failed = rows[rows["status"] != "ok"]
    if len(failed):
        # the cluster reported tasks lost with the worker (seen once, in a CI run with the
        # suite's other process beside it: 20 of 21): stored as errors, and the same
        # command with --retry-errors runs exactly those again
        # a warning, so that CI's summary shows what the cluster said
        warnings.warn(f"tasks failed on the cluster: {list(failed['error'].unique())}",
                      stacklevel=1)
        again = subprocess.run([*CLI, *ARGS, "--out", str(out), "--scheduler", address,
                                "--retry-errors"], capture_output=True, text=True, timeout=180)
        assert again.returncode == 0, again.stdout + again.stderr
        assert f"{len(failed)} task(s) run" in again.stdout, again.stdout
        rows = _rows(out)
    pd.testing.assert_frame_equal(rows, _rows(alone))
