"""Where a ``hems survival`` task's time goes, alone and with what the tasks of a process
share (issue 21, "Fast"), and MPC weeks per core-second of the task path against the bare
closed loop of the same week.

    PYTHONPATH=src python benchmarks/task_overhead.py                    # A, 1 July, 7 d
    PYTHONPATH=src python benchmarks/task_overhead.py --repeat 5 --json overhead.json
    PYTHONPATH=src python benchmarks/task_overhead.py --worker           # + in a Dask worker

For each controller (one 7-day task of size A from a summer midnight by default) and each
of ``--repeat`` rounds, the phases of a task are timed around the real calls
(``time.perf_counter``), the path of a task run alone (``alone``: resolved whole, its own
inputs, as before the sharing) and the study's path (``shared``: the size's and
controller's layers resolved once, the inputs sliced from the process's year,
``studies.scenario.shared_exogenous``, here from a frame's first window on, where a study
starts after ``SHARE_AFTER`` windows computed alone) in turn, so that both see the same
load:

* ``resolution``: the task's scenario (``scenario_or_error``, or ``extended_or_error`` on
  the size's and controller's scenario), its TOML and key (``resilience.task_key``); made
  by the study's planner, in the client, before any task runs;
* ``inputs``: the exogenous series less the house's warm-up (``build_exogenous``, or
  ``shared_exogenous`` with the window's warm-up already kept: the other controller's or
  size's task of the same start);
* ``house_warmup``: ``models.house.warmed_up_states`` on the window's inputs (alone: every
  task; shared: once per window and process, ``house_warmup_once_per_window``);
* ``controller_build``: ``control.factory.make_controller``; ``closed_loop``:
  ``sim.loop.run_closed_loop``; ``metrics_row``: ``metrics.run_metrics`` and
  ``survival.survival_times``;
* ``task_total`` and ``task_cpu``: ``survival.run_outage`` end to end, wall and CPU time;
  ``overhead`` = ``task_total`` less ``closed_loop`` (the part that is not the loop).

Medians over the rounds, in ms (``cpu_ms``: the same phases' CPU time); the three runs of
the loop in a round (the bare loop, the task alone, the task shared) change order every
round. The rates: MPC weeks per core-second (CPU time) of ``run_outage`` (alone and
shared) and of the bare closed loop of the same week (controller build and loop, the
inputs built beforehand, as ``hems bench`` times its loop), and their ratio: 1 is no
overhead. ``--worker`` runs the MPC task (shared path) and the bare loop in one Dask worker
of the study's own local cluster (``studies.engine.open_client``), in turn, the weather
scattered as a study does, under each of :data:`WORKER_SETTINGS`: Dask's defaults, its
sampling profiler off, and the nanny's environment without ``MALLOC_TRIM_THRESHOLD_``
(which Dask sets to 65536 by default, and which turns off glibc's dynamic mmap threshold).
On a shared machine the absolute times are noisy; quote the ratios measured in the same
run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import pandas as pd

from resilient_hems.config import ScenarioConfig, to_toml
from resilient_hems.control.factory import make_controller
from resilient_hems.exogenous import (
    Exogenous,
    build_exogenous,
    clear_sky,
    clearsky_bound_wh,
    clearsky_model_pv_wh,
)
from resilient_hems.metrics import run_metrics
from resilient_hems.models.house import (
    HouseModel,
    house_geometry,
    house_inputs,
    warmed_up_states,
)
from resilient_hems.models.loads import secondary_demand_w
from resilient_hems.models.pv import array_irradiance_w_m2, pv_energy_wh
from resilient_hems.sim.loop import run_closed_loop
from resilient_hems.studies import resilience as res
from resilient_hems.studies import scenario as scn
from resilient_hems.studies import survival as sv
from resilient_hems.systems import PAPER_SIZES
from resilient_hems.weather import select_period

Phases = dict[str, list[float]]


def _timed(phases: Phases, name: str, f: Callable[..., Any], *args: Any, **kw: Any) -> Any:
    """``f(*args, **kw)``, its wall time [s] added to ``phases[name]``, its CPU time to
    ``phases[name + ".cpu"]``."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = f(*args, **kw)
    phases.setdefault(name, []).append(time.perf_counter() - t0)
    phases.setdefault(f"{name}.cpu", []).append(time.process_time() - c0)
    return out


def _alone_row(task: sv.OutageTask, weather: pd.DataFrame) -> dict[str, Any]:
    """``run_outage`` as before the sharing: the task's own inputs (``build_exogenous``)."""
    shared, sv.shared_exogenous = sv.shared_exogenous, build_exogenous
    try:
        return sv.run_outage(task, weather)
    finally:
        sv.shared_exogenous = shared


def _task_times(phases: Phases, mode: str, run: Callable[..., dict[str, Any]],
                task: sv.OutageTask, weather: pd.DataFrame) -> None:
    w0, c0 = time.perf_counter(), time.process_time()
    row = run(task, weather)
    phases.setdefault(f"{mode}.task_total", []).append(time.perf_counter() - w0)
    phases.setdefault(f"{mode}.task_cpu", []).append(time.process_time() - c0)
    if row["status"] != "ok":
        raise RuntimeError(f"the task failed: {row['error']}")


def _metrics_row(cfg: ScenarioConfig, ts: pd.DataFrame) -> dict[str, Any]:
    """What ``run_outage`` makes of a run's records: its metrics and survival times."""
    step = cfg.simulation.step_s
    metrics = run_metrics(ts, step, cfg.fridge.t_low_c, cfg.fridge.t_high_c,
                          food=cfg.food_safety.rules())
    return {**metrics, **sv.survival_times(ts, metrics, step, cfg.fridge.t_high_c)}


def _bare(phases: Phases, scenario: scn.Scenario, exo: Exogenous) -> None:
    """The bare loop of the task's week (controller build and loop, as ``hems bench``
    times it) and what ``run_outage`` makes of its records."""
    cfg = scenario.config
    c0 = time.process_time()
    built = _timed(phases, "controller_build", make_controller, scenario.run)
    ts = _timed(phases, "closed_loop", run_closed_loop, cfg, built, exo)
    phases.setdefault("bare_loop_cpu", []).append(time.process_time() - c0)
    _timed(phases, "metrics_row", _metrics_row, cfg, ts)


def _inputs_parts(phases: Phases, cfg: ScenarioConfig, weather: pd.DataFrame) -> None:
    """``build_exogenous``'s own calls, one by one (what the shared path slices)."""
    sim, site, step = cfg.simulation, cfg.site, cfg.simulation.step_s

    def t(name: str, f: Callable[..., Any], *args: Any) -> Any:
        return _timed(phases, f"parts.{name}", f, *args)

    period = t("select_period", select_period, weather, pd.Timestamp(sim.start),
               sim.n_steps + cfg.controller.horizon_steps, step)
    irradiance = t("pv_irradiance", array_irradiance_w_m2, period, cfg.pv, site)
    t("pv_energy", pv_energy_wh, irradiance, period["temp_air"].to_numpy(dtype=float),
      period["wind_speed"].to_numpy(dtype=float), cfg.pv, step)
    geometry = t("house_geometry", house_geometry, period.index, site.latitude_deg,
                 site.longitude_deg, step)
    house = t("house_model", HouseModel.of, cfg.house, step)
    t("house_inputs", house_inputs, period, cfg.house, site.latitude_deg, site.longitude_deg,
      step, geometry)
    t("secondary", secondary_demand_w, period.index, cfg.loads.secondary)
    sky = t("clear_sky", clear_sky, period, cfg)
    clear = t("clearsky_pv", clearsky_model_pv_wh, period, sky, cfg)
    t("clearsky_bound", clearsky_bound_wh, clear, step)
    del house


def measure(controller: str, size_name: str, start: pd.Timestamp, days: float, repeat: int,
            base: ScenarioConfig, year: pd.DataFrame, digest: str) -> dict[str, Any]:
    """The phases of one task of ``controller``, alone and shared, medians [ms]."""
    size = PAPER_SIZES[size_name]
    window = res.window_layer(start, days)
    head = scn.scenario_or_error(base, controller, system=size)
    phases: Phases = {}
    for i in range(repeat):
        # resolution: whole, and on the size's and controller's scenario
        for mode, resolve in (
                ("alone", lambda: scn.scenario_or_error(base, controller, system=size,
                                                        options=[window])),
                ("shared", lambda: scn.extended_or_error(*head, [window]))):

            def resolved(resolve: Callable[[], Any] = resolve) -> tuple[Any, str]:
                scenario, _ = resolve()
                return scenario, res.task_key(to_toml(scenario.config), controller, digest)

            scenario, key = _timed(phases, f"{mode}.resolution", resolved)
        assert scenario is not None
        cfg = scenario.config
        task = sv.OutageTask(key, size, controller, start.isoformat(),
                             (start + pd.Timedelta(days=days)).isoformat(), days, scenario)
        # inputs: alone, then shared (the window's warm-up kept by the call before)
        exo = _timed(phases, "alone.inputs_with_warmup", build_exogenous, cfg, year)
        scn.shared_exogenous(cfg, year)
        _timed(phases, "shared.inputs", scn.shared_exogenous, cfg, year)
        _timed(phases, "house_warmup", warmed_up_states, exo.house,
               house_inputs(exo.weather, cfg.house, cfg.site.latitude_deg,
                            cfg.site.longitude_deg, cfg.simulation.step_s,
                            exo.house_geometry))
        _inputs_parts(phases, cfg, year)
        # what both paths do alike and the bare loop's core-seconds, and the whole task
        # alone and shared: the three runs of the loop in a new order each round
        runs = [partial(_bare, phases, scenario, exo),
                partial(_task_times, phases, "alone", _alone_row, task, year),
                partial(_task_times, phases, "shared", sv.run_outage, task, year)]
        for run in runs[i % 3:] + runs[:i % 3]:
            run()
    ms = {k: 1e3 * statistics.median(v) for k, v in phases.items()}
    cpu = {k[:-4]: v for k, v in ms.items() if k.endswith(".cpu")}
    common = {k: ms[k] for k in ("controller_build", "closed_loop", "metrics_row")}
    alone = {"resolution": ms["alone.resolution"],
             "inputs": ms["alone.inputs_with_warmup"] - ms["house_warmup"],
             "house_warmup": ms["house_warmup"], **common,
             "task_total": ms["alone.task_total"], "task_cpu": ms["alone.task_cpu"]}
    shared = {"resolution": ms["shared.resolution"], "inputs": ms["shared.inputs"],
              "house_warmup": 0.0, **common, "task_total": ms["shared.task_total"],
              "task_cpu": ms["shared.task_cpu"],
              "house_warmup_once_per_window": ms["house_warmup"]}
    for p in (alone, shared):
        p["overhead"] = p["task_total"] - p["closed_loop"]
        p["overhead_but_resolution"] = (p["inputs"] + p["house_warmup"]
                                        + p["controller_build"] + p["metrics_row"])
    weeks = days / 7.0
    rates = {"bare_closed_loop": weeks / (ms["bare_loop_cpu"] / 1e3),
             "task_alone": weeks / (ms["alone.task_cpu"] / 1e3),
             "task_shared": weeks / (ms["shared.task_cpu"] / 1e3)}
    return {
        "alone": alone, "shared": shared,
        "cpu_ms": {"alone": {"resolution": cpu["alone.resolution"],
                             "inputs": cpu["alone.inputs_with_warmup"] - cpu["house_warmup"],
                             "house_warmup": cpu["house_warmup"]},
                   "shared": {"resolution": cpu["shared.resolution"],
                              "inputs": cpu["shared.inputs"]},
                   **{k: cpu[k] for k in ("controller_build", "closed_loop", "metrics_row")}},
        "inputs_parts_alone": {k[6:]: v for k, v in ms.items() if k.startswith("parts.")},
        "ratio_shared_to_alone": {k: shared[k] / alone[k] for k in (
            "resolution", "inputs", "overhead_but_resolution", "task_total", "task_cpu")},
        "weeks_per_core_s": rates,
        "task_to_bare_loop": {"alone": rates["task_alone"] / rates["bare_closed_loop"],
                              "shared": rates["task_shared"] / rates["bare_closed_loop"]},
        "rounds": repeat,
    }


def once_per_process(base: ScenarioConfig, year: pd.DataFrame, start: pd.Timestamp,
                     days: float) -> dict[str, float]:
    """What the first task of a process pays for the sharing: the year's series [ms]."""
    cfg = scn.resolve_scenario(base, "baseline", system=PAPER_SIZES["A"],
                               options=[res.window_layer(start, days)]).config
    scn.clear_shared_inputs()
    t0 = time.perf_counter()
    scn.shared_exogenous(cfg, year)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    scn.shared_exogenous(cfg, year)
    again = time.perf_counter() - t0
    return {"first_task_inputs_ms": 1e3 * first, "next_task_inputs_ms": 1e3 * again,
            "year_series_ms": 1e3 * (first - again)}


def plan_per_task(base: ScenarioConfig, year: pd.DataFrame, digest: str, days: float
                  ) -> dict[str, float]:
    """``survival.make_tasks`` for the daily-start year of size A, both controllers [ms per
    task]: the planner's resolution, keys and tasks, as a study makes them."""
    spec = sv.SurvivalSpec(sizes=(PAPER_SIZES["A"],), max_days=days)
    t0 = time.perf_counter()
    tasks = sv.make_tasks(spec, base, year, digest)
    return {"tasks": len(tasks), "ms_per_task": 1e3 * (time.perf_counter() - t0) / len(tasks)}


Clocks = tuple[float, float, float]  # wall, process CPU, this thread's CPU [s]


def _clocks() -> Clocks:
    return time.perf_counter(), time.process_time(), time.thread_time()


def _since(t0: Clocks) -> Clocks:
    now = _clocks()
    return now[0] - t0[0], now[1] - t0[1], now[2] - t0[2]


def _worker_task(task: sv.OutageTask, weather: pd.DataFrame) -> Clocks:
    t0 = _clocks()
    row = sv.run_outage(task, weather)
    if row["status"] != "ok":
        raise RuntimeError(row["error"])
    return _since(t0)


def _worker_bare(task: sv.OutageTask, weather: pd.DataFrame) -> Clocks:
    assert task.scenario is not None
    exo = build_exogenous(task.scenario.config, weather)
    t0 = _clocks()
    run_closed_loop(task.scenario.config, make_controller(task.scenario.run), exo)
    return _since(t0)


def _worker_setup() -> dict[str, Any]:
    import dask

    from resilient_hems.control.mpc.dp.passes import compiled

    scn.SHARE_AFTER = 0  # the shared path from the first window on
    return {"kernels": compiled().kind,
            "profiler": bool(dask.config.get("distributed.worker.profile.enabled")),
            "MALLOC_TRIM_THRESHOLD_": os.environ.get("MALLOC_TRIM_THRESHOLD_")}


WORKER_SETTINGS: dict[str, Callable[[], dict[str, Any]]] = {
    "dask_defaults": lambda: {},
    "profiler_off": lambda: {"distributed.worker.profile.enabled": False},
    # the nanny's environment without glibc's trim threshold (None unsets it): setting it
    # at all turns off malloc's dynamic mmap threshold, so every large array is an mmap,
    # page-faulted in and given back by munmap
    "no_malloc_trim": lambda: {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_":
                               None},
}
"""The worker settings ``--worker`` compares (Dask configuration set around the cluster)."""


def in_worker(base: ScenarioConfig, year: pd.DataFrame, digest: str, start: pd.Timestamp,
              days: float, repeat: int, settings: dict[str, Any]) -> dict[str, Any]:
    """The MPC task (shared path) and the bare loop of its week in one worker of the
    study's local cluster (``engine.open_client``), in turn, with the Dask configuration
    ``settings``: MPC weeks per core-second of each (the worker process's CPU time, user
    and system; the task thread's alone says little, the MPC solves in a thread of its
    own), and their ratio."""
    import dask
    import distributed  # its defaults, before one of them is set

    from resilient_hems.studies.engine import Engine, open_client

    del distributed
    tasks = sv.make_tasks(sv.SurvivalSpec(sizes=(PAPER_SIZES["A"],), max_days=days),
                          base, year, digest)
    (mpc,) = [t for t in tasks if t.controller == "mpc" and t.start == start.isoformat()]
    (warm,) = [t for t in tasks if t.controller == "baseline" and t.start == start.isoformat()]
    times: dict[str, list[Clocks]] = {"task": [], "bare": []}
    # a nanny sets its pre-spawn environment in this process's and leaves it there
    environ = dict(os.environ)
    for name in ("MALLOC_TRIM_THRESHOLD_",):
        if f"distributed.nanny.pre-spawn-environ.{name}" in settings:
            os.environ.pop(name, None)
    try:
        with dask.config.set(settings), open_client(Engine(workers=1)) as client:
            setup = next(iter(client.run(_worker_setup).values()))
            [remote] = client.scatter([year], broadcast=True, hash=False)
            client.submit(_worker_task, warm, remote, pure=False).result()  # imports, year
            runs = [("task", _worker_task), ("bare", _worker_bare)]
            for i in range(repeat):  # in turn, each first every other round
                for name, run in runs[i % 2:] + runs[:i % 2]:
                    times[name].append(client.submit(run, mpc, remote, pure=False).result())
    finally:
        os.environ.clear()
        os.environ.update(environ)
    med = {k: [statistics.median(c[i] for c in v) for i in range(3)] for k, v in times.items()}
    weeks = days / 7.0
    rates = {"task_shared": weeks / med["task"][1], "bare_closed_loop": weeks / med["bare"][1],
             "task_shared_thread": weeks / med["task"][2],
             "bare_closed_loop_thread": weeks / med["bare"][2]}
    return {**setup, "wall_s": {k: v[0] for k, v in med.items()},
            "cpu_s": {k: v[1] for k, v in med.items()},
            "thread_cpu_s": {k: v[2] for k, v in med.items()}, "weeks_per_core_s": rates,
            "task_to_bare_loop": rates["task_shared"] / rates["bare_closed_loop"],
            "rounds": repeat}


def _commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).parent, check=True)
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="A", choices=sorted(PAPER_SIZES))
    ap.add_argument("--start", default="2017-07-01", help="local midnight of the outage")
    ap.add_argument("--days", type=float, default=7.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--controllers", default="baseline,mpc")
    ap.add_argument("--worker", action="store_true",
                    help="also time the MPC task and the bare loop in a Dask worker")
    ap.add_argument("--json", type=Path, help="write the results here too")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")  # the year's resampling, pvlib's deprecations
    scn.SHARE_AFTER = 0  # the shared path from the first window on (a study's, after 8)
    from resilient_hems.control.mpc.dp.passes import compiled

    base = res.study_base(ScenarioConfig())
    year = res.load_weather(base)
    digest = res.weather_sha256(year)
    start = pd.Timestamp(args.start, tz=year.index.tz)
    out: dict[str, Any] = {
        "benchmark": "benchmarks/task_overhead.py", "commit": _commit(),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": sys.version.split()[0]},
        "kernels": compiled().kind,
        "task": {"size": args.size, "start": start.isoformat(), "days": args.days,
                 "steps": round(args.days * 86400 / base.simulation.step_s)},
        "once_per_process": once_per_process(base, year, start, args.days),
        "plan": plan_per_task(base, year, digest, args.days),
        "controllers": {},
    }
    for controller in args.controllers.split(","):
        out["controllers"][controller] = measure(controller, args.size, start, args.days,
                                                 args.repeat, base, year, digest)
    out["shared_held"] = scn.shared_inputs_held()
    if args.worker:
        out["worker"] = {
            name: in_worker(base, year, digest, start, args.days, args.repeat, settings())
            for name, settings in WORKER_SETTINGS.items()}
    text = json.dumps(out, indent=1)
    if args.json:
        args.json.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
