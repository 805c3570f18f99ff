"""Nothing lost, nothing left behind: a year study killed with SIGKILL at a random moment
(after some parts are on disk) leaves no worker alive and, rerun with the same command,
ends with exactly the rows of a study that ran through. Interrupted instead (SIGINT, as
Ctrl-C sends it to the whole process group, or SIGTERM to the group), it ends with one line
saying how many tasks are stored, exit code 128 + the signal's number, no worker's
traceback, no leaked semaphore and no process left, and resumes (issue 18, item 7)."""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import psutil
import pyarrow.parquet as pq
import pytest

ARGS = ["--days", "1", "--every-days", "12", "--sizes", "A,F", "--controllers", "baseline",
        "--tolerance-h", "0.25", "--cheapest", "fridge_ok>=0.9", "--controller", "baseline",
        "--batch", "4", "--flush-s", "0.5"]
"""31 starts x 2 sizes of 1-day baseline outages: about 10 s of one core."""

CMD = [sys.executable, "-m", "resilient_hems.cli", "resilience", *ARGS]


def _summary(folder: Path) -> dict:
    summary = json.loads((folder / "summary.json").read_text())
    for k in ("wall_s", "computed_now"):
        summary["study"].pop(k)
    return summary


def test_a_killed_study_leaves_no_worker_and_resumes_to_identical_rows(tmp_path, still_alive,
                                                                      stored_rows):
    straight = tmp_path / "straight"
    # the reference runs in this process: the same tasks, no cluster
    done = subprocess.run([*CMD, "--out", str(straight), "--workers", "0"], check=True,
                          capture_output=True, text=True)
    assert "baseline: A at $1100" in done.stdout or "baseline: F at $2200" in done.stdout

    resumed = tmp_path / "resumed"
    args = [*CMD, "--out", str(resumed), "--workers", "2"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    parts = resumed / "windows.parquet"
    deadline = time.monotonic() + 180
    while not list(parts.glob("part-*.parquet")) and time.monotonic() < deadline:
        assert proc.poll() is None, "the study ended before it wrote a part"
        time.sleep(0.05)
    time.sleep(random.uniform(0.0, 1.5))
    family = psutil.Process(proc.pid).children(recursive=True)
    assert len(family) >= 2  # the two workers (and multiprocessing's resource tracker)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # the workers die with the study: none is left to compute or write after it
    assert not still_alive(family)
    # every part on disk is complete (written under a temporary name, then renamed)
    written = sorted(parts.glob("part-*.parquet"))
    killed_rows = sum(pq.read_table(p).num_rows for p in written)
    assert written and 0 < killed_rows < 2 * 31  # killed midway

    again = subprocess.run(args, check=True, capture_output=True, text=True)
    assert f"{killed_rows} found done" in again.stdout
    pd.testing.assert_frame_equal(stored_rows(resumed / "windows.parquet"),
                                  stored_rows(straight / "windows.parquet"))
    # each task once: what was on disk was skipped, what was not was run once
    assert sum(pq.read_table(p).num_rows for p in parts.glob("part-*.parquet")) == 2 * 31
    assert _summary(resumed) == _summary(straight)


INTERRUPTED = [sys.executable, "-m", "resilient_hems.cli", "resilience", "--sizes", "A",
               "--every-days", "60", "--controllers", "baseline", "--workers", "2",
               "--batch", "1", "--flush-s", "0.5"]
"""Seven 7-day baseline windows on two workers, each row on disk within half a second:
about 20 s a signal."""

LINE = re.compile(r"interrupted: (\d+) of (\d+) tasks stored; rerun the same command to "
                  r"resume")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_interrupt_to_the_group_is_one_line_and_the_study_resumes(tmp_path, signum,
                                                                     still_alive):
    out = tmp_path / "r"
    args = [*INTERRUPTED, "--out", str(out)]
    with open(tmp_path / "stderr", "w+") as err:
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=err,
                                start_new_session=True)
        parts = out / "windows.parquet"
        deadline = time.monotonic() + 120
        while not list(parts.glob("part-*.parquet")) and time.monotonic() < deadline:
            assert proc.poll() is None, "the study ended before it stored a task"
            time.sleep(0.05)
        family = psutil.Process(proc.pid).children(recursive=True)
        os.killpg(proc.pid, signum)
        rc = proc.wait(timeout=60)
        err.seek(0)
        stderr = err.read()
    assert rc == 128 + signum, stderr
    assert "Traceback" not in stderr
    assert "leaked semaphore" not in stderr
    lines = [line for line in stderr.splitlines() if line.startswith("interrupted:")]
    assert len(lines) == 1, stderr
    stored, total = map(int, LINE.fullmatch(lines[0]).groups())
    assert 1 <= stored <= total == 7
    assert not still_alive(family)

    again = subprocess.run(args, capture_output=True, text=True, timeout=180, check=False)
    assert again.returncode == 0, again.stderr
    assert f"{total - stored} task(s) run, {stored} found done; {total} ok" in again.stdout


def test_a_ctrl_c_while_the_workers_are_spawned_is_not_lost(tmp_path, still_alive):
    """The parent ignores SIGINT while its workers are spawned (they must inherit it
    ignored); a Ctrl-C to the group then was dropped and the study ran on to the end. A
    witness process in the group sees it now, and the study ends with the one line once
    the cluster is up. The signal goes as soon as the first worker process exists, inside
    that window."""
    out = tmp_path / "r"
    with open(tmp_path / "stderr", "w+") as err:
        proc = subprocess.Popen([*INTERRUPTED, "--out", str(out)], stdout=subprocess.DEVNULL,
                                stderr=err, start_new_session=True)
        parent, deadline = psutil.Process(proc.pid), time.monotonic() + 60

        def spawning() -> bool:
            try:
                return any("--multiprocessing-fork" in c.cmdline() for c in parent.children())
            except psutil.Error:
                return False

        while not spawning() and time.monotonic() < deadline:
            assert proc.poll() is None, "the study ended before it started its workers"
            time.sleep(0.002)
        family = parent.children(recursive=True)
        os.killpg(proc.pid, signal.SIGINT)
        rc = proc.wait(timeout=60)
        err.seek(0)
        stderr = err.read()
    assert rc == 130, stderr
    assert "Traceback" not in stderr
    lines = [line for line in stderr.splitlines() if line.startswith("interrupted:")]
    assert len(lines) == 1, stderr
    assert not still_alive(family)  # the witness too
