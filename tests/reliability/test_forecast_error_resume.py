"""Nothing lost, nothing left behind, for the forecast-error study too: killed with SIGKILL
at a random moment (after some parts are on disk) it leaves no worker alive and, rerun, ends
with exactly the rows of a study that ran through (``studies.engine``, shared with
``hems resilience``: tests/reliability/test_resilience_resume.py)."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time

import pandas as pd
import psutil
import pyarrow.parquet as pq

from resilient_hems.studies import forecast_error as fe
from resilient_hems.studies.engine import Engine

SPEC = ("fe.ForecastErrorSpec(forecasters=(fe.perfect(), fe.Forecaster('persistence'), "
        "fe.noisy(30.0, 0), fe.noisy(30.0, 1)), controllers=('baseline',), irma_days=1.0, "
        "year_every_days=56, year_days=1.0)")
"""1-day baseline runs of four forecasters on the Irma day and 7 days of the year: 32
tasks, about 10 s of one core."""

DRIVER = f"""
import sys
from pathlib import Path

from resilient_hems.studies import forecast_error as fe
from resilient_hems.studies.engine import Engine

SPEC = {SPEC}

if __name__ == "__main__":  # a spawned worker imports this file too
    result = fe.run_forecast_error(SPEC, Path(sys.argv[1]),
                                   Engine(workers=2, batch=2, flush_s=0.3))
    print(f"{{result.computed}} run, {{result.skipped}} found done")
"""
TASKS = 8 * 4


def test_a_killed_study_leaves_no_worker_and_resumes_to_identical_rows(tmp_path, still_alive,
                                                                      stored_rows):
    driver = tmp_path / "driver.py"
    driver.write_text(DRIVER)
    resumed = tmp_path / "resumed"
    proc = subprocess.Popen([sys.executable, str(driver), str(resumed)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "PYTHONWARNINGS": "ignore"})
    parts = resumed / fe.STORE
    deadline = time.monotonic() + 120
    while not list(parts.glob("part-*.parquet")) and time.monotonic() < deadline:
        assert proc.poll() is None, "the study ended before it wrote a part"
        time.sleep(0.05)
    time.sleep(random.uniform(0.0, 1.0))
    family = psutil.Process(proc.pid).children(recursive=True)
    assert len(family) >= 2  # the two workers (and multiprocessing's resource tracker)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not still_alive(family)  # the workers died with the study
    written = sorted(parts.glob("part-*.parquet"))
    killed_rows = sum(pq.read_table(p).num_rows for p in written)
    assert written and 0 < killed_rows < TASKS  # killed midway

    # the reference, meanwhile: the same tasks in this process, straight through
    straight = fe.run_forecast_error(eval(SPEC, {"fe": fe}), tmp_path / "straight",
                                     Engine(workers=0))
    assert straight.computed == TASKS

    again = subprocess.run([sys.executable, str(driver), str(resumed)], check=True,
                           capture_output=True, text=True, timeout=180)
    assert f"{TASKS - killed_rows} run, {killed_rows} found done" in again.stdout
    pd.testing.assert_frame_equal(stored_rows(resumed / fe.STORE),
                                  stored_rows(tmp_path / "straight" / fe.STORE))
    # each task once: what was on disk was skipped, what was not was run once
    assert sum(pq.read_table(p).num_rows for p in parts.glob("part-*.parquet")) == TASKS
