"""Nothing lost: a reproduction killed at a random point and restarted ends with the same
results as one that ran through."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

from resilient_hems.config import ScenarioConfig, to_toml

CMD = [sys.executable, "-m", "resilient_hems.cli", "reproduce", "--workers", "2"]


def _processes_naming(folder: Path) -> list[int]:
    """Live processes whose command line names ``folder`` (the run and its workers)."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:
            continue
        if entry.name.isdigit() and str(folder).encode() in cmd:
            found.append(int(entry.name))
    return found


def _results(path: Path) -> dict:
    summary = json.loads((path / "summary.json").read_text())
    return {n: {k: v for k, v in m.items() if not k.startswith("solve_time_s")}
            for n, m in summary.items()}


def test_killed_run_resumes_to_identical_results(tmp_path):
    cfg = tmp_path / "short.toml"
    cfg.write_text(to_toml(ScenarioConfig().updated(simulation={"days": 0.5})))
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    straight = tmp_path / "straight"
    subprocess.run([*CMD, "--config", str(cfg), "--out", str(straight)], check=True, env=env,
                   capture_output=True)

    resumed = tmp_path / "resumed"
    args = [*CMD, "--config", str(cfg), "--out", str(resumed)]
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    # kill it once at least one run has finished, at a random moment after that
    deadline = time.monotonic() + 120
    while not list(resumed.glob("metrics_*.json")) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(random.uniform(0.0, 1.0))
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # its workers die with it: none is left to write into the folder after it
    deadline = time.monotonic() + 5
    while _processes_naming(resumed) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _processes_naming(resumed)
    if (resumed / "summary.json").exists():  # killed after its results were complete
        assert (resumed / "table.md").exists() and list(resumed.glob("fig*.png"))
        assert _results(resumed) == _results(straight)
    # no half-written file under a final name: every CSV present parses to the full length
    for csv in resumed.glob("timeseries_*.csv"):
        assert len(csv.read_text().splitlines()) == 72 + 1

    subprocess.run(args, check=True, env=env, capture_output=True)
    assert _results(resumed) == _results(straight)
