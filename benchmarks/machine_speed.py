"""How fast is this machine right now? A calibration to record beside a timed study, since
this VM's speed follows its host's load, which it cannot see (BENCHMARKS.md, "The survival
study's 60-minute target": the same tasks took 1.7x the CPU 45 minutes apart, with 0-3 %
steal).

    python benchmarks/machine_speed.py                      # one reading, printed
    python benchmarks/machine_speed.py --json speed.jsonl   # appended as one JSON line

Two readings, both CPU seconds of this process (``time.process_time``), so that a second
process on the other core changes them only through the shared caches and the host:

* ``irma_mpc_week_cpu_s``: the default scenario's closed loop (the Irma week, the MPC, 1008
  steps) run twice in this process, the second timed: the work of one survival task, the
  quantity whose rate sets the study's wall time (a study's task costs about 1.1x this in a
  worker, ``benchmarks/task_overhead.py``);
* ``python_loop_cpu_s``: ``sum(range(10**8))``, a reference that involves none of the
  package.

The 60-minute target's arithmetic: the study is 2,190 MPC weeks and 2,190 baseline weeks on
two workers, so it needs about ``irma_mpc_week_cpu_s`` <= 3.0 s (BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import json
import time
from datetime import UTC, datetime
from pathlib import Path

from resilient_hems.config import ScenarioConfig
from resilient_hems.studies.scenario import resolve_scenario, run_scenario


def python_loop_cpu_s() -> float:
    c0 = time.process_time()
    sum(range(10**8))
    return time.process_time() - c0


def irma_mpc_week() -> dict[str, float]:
    scenario = resolve_scenario(ScenarioConfig(), "mpc")
    run_scenario(scenario)  # the kernels' and pandas' first-call costs
    c0, w0 = time.process_time(), time.perf_counter()
    run = run_scenario(scenario)
    return {"irma_mpc_week_cpu_s": time.process_time() - c0,
            "irma_mpc_week_wall_s": time.perf_counter() - w0,
            "solve_ms_p50": 1e3 * float(run.timeseries["solve_time_s"].median())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="append the reading to this JSON-lines file")
    args = parser.parse_args()
    reading = {"at": datetime.now(UTC).isoformat(timespec="seconds"),
               "python_loop_cpu_s": python_loop_cpu_s(), **irma_mpc_week()}
    print(" ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}"
                   for k, v in reading.items()))
    if args.json:
        with args.json.open("a") as f:
            f.write(json.dumps(reading) + "\n")


if __name__ == "__main__":
    main()
