"""The whole benchmark: run the cases, compare them, evaluate the targets."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import numpy as np

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.mpc.dp import warm_up_kernels
from resilient_hems.control.mpc.dp.passes import compiled
from resilient_hems.control.mpc.problem import controller_model
from resilient_hems.exogenous import build_exogenous
from resilient_hems.sim.loop import Progress
from resilient_hems.studies.bench.cases import (
    CaseSpec,
    ReferenceSettings,
    case_summary,
    run_case,
    run_case_isolated,
    solver_label,
)
from resilient_hems.studies.bench.environment import environment, peak_rss_mb
from resilient_hems.studies.bench.options import (
    COMPARED,
    FINE_GRID,
    GUARANTEE_REL_GAP,
    MPC_CASES,
    SAMPLE_METHODS,
    SYSTEM_DAYS,
    SYSTEMS,
    TARGETS,
    BenchOptions,
    ProgressFactory,
)
from resilient_hems.studies.bench.sampling import (
    compare_on_sample,
    every_solve_check,
    quality_check,
)
from resilient_hems.studies.scenario import resolve_scenario, with_options


def _measured_gap(comp: dict[str, Any] | None) -> dict[str, Any]:
    if comp is None:
        return {}
    s = comp["stats"]["shipped"]
    return {"max_gap": s["gap_vs_best_max"], "median_gap": s["gap_vs_best_median"],
            "max_gap_vs_bound": s["gap_vs_bound_max"],
            "n_proven_within_guarantee": s["n_proven_within_guarantee"],
            "gap_basis": f"(J - best J found)/abs(best J), {s['n']} sampled solves"}


Checkpoint = Callable[[dict[str, Any]], None]
"""Receives the results so far (JSON-ready, ``"complete": False``) after each stage."""


def run_bench(
    opts: BenchOptions | None = None,
    cfg: ScenarioConfig | None = None,
    progress: ProgressFactory | None = None,
    checkpoint: Checkpoint | None = None,
) -> dict[str, Any]:
    """Run the benchmark; returns everything (JSON-ready; write it with ``write_json``,
    ``"complete": True``). ``checkpoint`` gets what is done after every case and every
    comparison, so a run that dies keeps its finished parts."""
    opts = BenchOptions() if opts is None else opts
    t_start = time.perf_counter()
    env = environment()  # the commit this run starts from
    base = ScenarioConfig() if cfg is None else cfg
    week = ("bench days", {"simulation": {"days": float(opts.days)}})
    main_cfg = with_options(base, [week])
    methods = [m for m in SAMPLE_METHODS if m in opts.cases]
    # the kernels' first call (a compile on a fresh machine, else a load from the disk
    # cache), once and on its own; each case process loads them again in its build step
    kernels = {"first_call_s": warm_up_kernels(controller_model(main_cfg)),
               **compiled().report()}

    def bar(name: str, total: int) -> Progress | None:
        return None if progress is None else progress(name, total)

    def run(spec: CaseSpec) -> dict[str, Any]:
        cb = bar(spec.name, spec.cfg.simulation.n_steps)
        if opts.isolate:
            res = run_case_isolated(spec, cb)
            res["isolated"] = True
        else:
            res = run_case(spec, cb)
        res["summary"] = case_summary(spec, res)
        return res

    specs = []
    for name in MPC_CASES:
        if name in SYSTEMS and name in opts.cases:
            days = float(min(opts.days, SYSTEM_DAYS.get(name, opts.days)))
            sized = (f"bench case {name}", {**SYSTEMS[name], "simulation": {"days": days}})
            specs.append(CaseSpec(name, resolve_scenario(base, "mpc", options=[sized]).run))
        elif name in opts.cases:
            specs.append(CaseSpec(name, resolve_scenario(base, name, options=[week]).run))
    if "baseline" in opts.cases:
        specs.append(CaseSpec("baseline",
                              resolve_scenario(base, "baseline", options=[week]).run))
    runs: dict[str, tuple[CaseSpec, dict[str, Any]]] = {}
    comparisons: dict[str, Any] = {}
    every_by_case: dict[str, Any] = {}
    quality = None
    quality_cases: list[dict[str, Any]] = []

    def assemble() -> dict[str, Any]:
        cases = []
        for name, (_, res) in runs.items():
            summary = dict(res["summary"])
            if summary["gap_basis"] == "not proven by the solver":
                summary.update(_measured_gap(comparisons.get(name)))
            cases.append(summary)
        return {
            "benchmark": "hems bench",
            "complete": False,
            "options": asdict(opts),
            "scenario": {"weather": "Irma week (bundled)" if not base.weather.path else
                         base.weather.path, "start": base.simulation.start.isoformat(),
                         "days": opts.days, "horizon_steps": base.controller.horizon_steps,
                         "step_s": base.simulation.step_s},
            **env,
            "kernels": kernels,
            "cases": cases + quality_cases,
            "comparisons": list(comparisons.values()),
            "quality": quality,
            "every_solve": every_by_case.get("mpc"),
            "every_solve_by_case": every_by_case,
        }

    def done_so_far() -> None:
        if checkpoint is not None:
            checkpoint(json_ready(assemble()))

    for spec in specs:
        runs[spec.name] = (spec, run(spec))
        done_so_far()

    # each case's own inputs: size F's PV is twice system A's
    exos = {name: build_exogenous(spec.cfg) for name, (spec, _) in runs.items()
            if name in COMPARED}
    for name, (spec, res) in runs.items():
        if name not in exos:
            continue
        n_samples = len(range(0, len(res["ts"]), opts.sample_every))
        comparisons[name] = compare_on_sample(name, spec, res, exos[name], opts, methods,
                                              bar(f"sample {name}", n_samples))
        done_so_far()
    for name, (spec, res) in runs.items():
        if name not in exos:
            continue
        n_checked = len(range(0, len(res["ts"]), opts.check_every))
        every_by_case[name] = every_solve_check(name, spec, res, exos[name], opts,
                                                bar(f"every solve {name}", n_checked))
        done_so_far()

    if "quality" in opts.cases:
        day = resolve_scenario(base, "mpc", options=[("one day", {"simulation": {"days": 1.0}})])
        cfg1 = day.config
        ship_spec = CaseSpec("mpc_1day", day.run)
        if opts.days == 1 and "mpc" in runs:
            ship = runs["mpc"][1]
        else:
            ship = run(ship_spec)
            quality_cases.append(ship["summary"])
        settings = ReferenceSettings(opts.ref_gap, opts.ref_loop_limit_s, opts.threads)
        ref_spec = CaseSpec("mpc_1day_reference", day.run, grid=FINE_GRID,
                            reference=settings if opts.reference == "milp" else None)
        ref = run(ref_spec)
        quality_cases.append(ref["summary"])
        done_so_far()
        exo1 = build_exogenous(cfg1)
        n_q = len(range(0, cfg1.simulation.n_steps, opts.quality_every))
        quality = quality_check(cfg1, ship, ref, exo1, opts, bar("quality bounds", n_q))
        quality["reference_method"] = solver_label(ref_spec)

    result = {**assemble(), "complete": True, "commit_at_end": environment()["commit"]}
    result["targets"] = evaluate_targets(result)
    result["bench_process_peak_rss_mb"] = peak_rss_mb()
    result["bench_wall_s"] = time.perf_counter() - t_start
    return json_ready(result)


def evaluate_targets(result: dict[str, Any]) -> list[dict[str, Any]]:
    """The issue's targets for the default MPC, and the same for the other compared cases
    (the paper's formulation, size F): value, target, pass (None if not run)."""
    out: list[dict[str, Any]] = []

    def add(name: str, value: Any, target: str, ok: bool | None) -> None:
        out.append({"name": name, "value": value, "target": target, "pass": ok})

    def at_most(name: str, value: Any, limit: float) -> None:
        add(name, value, f"<= {limit:g}", None if value is None else bool(value <= limit))

    comps = {c["case"]: c for c in result["comparisons"]}
    for case in result["cases"]:
        name = case["name"]
        if name not in COMPARED:
            continue
        pre = "" if name == "mpc" else f"{name}: "
        comp = comps.get(name)
        add(f"{pre}fallbacks", case["n_fallbacks"], "0", case["n_fallbacks"] == 0)
        if name == "mpc":
            add("time-limit solves (reported)", case["n_time_limit"], "reported", True)
        mg = case.get("max_gap")
        at_most(f"{pre}optimality guarantee: max gap (see gap_basis)", mg, GUARANTEE_REL_GAP)
        if comp is not None:
            s = comp["stats"]["shipped"]
            add(f"{pre}sampled solves proven within it by a HiGHS bound",
                f"{s['n_proven_within_guarantee']}/{s['n']}", "reported", True)
        every = result["every_solve_by_case"].get(name)
        if every is not None and every["n_compared"]:
            at_most(f"{pre}every solve ({every['n_compared']}): max J gap vs the 4x finer DP",
                    every["gap_max"], TARGETS["every_solve_gap"])
            add(f"{pre}solves above the guarantee (reported by step in the JSON)",
                every["n_above_guarantee"], "reported", True)
            if every.get("certify_limit_s") is not None:
                add(f"every solve proven within {GUARANTEE_REL_GAP:g} by a HiGHS bound "
                    f"({every['certify_limit_s']:g} s each; the rest reported)",
                    f"{every['n_certified']}/{every['n_checked']}", "reported", True)
        loop_limit = TARGETS["closed_loop_s"] * case["days"] / 7.0
        for key, label, limit in (
                ("solve_time_median_s", "per-solve p50 (s)", TARGETS["solve_time_median_s"]),
                ("solve_time_p95_s", "per-solve p95 (s)", TARGETS["solve_time_p95_s"]),
                ("solve_time_max_s", "per-solve max (s)", TARGETS["solve_time_max_s"]),
                ("closed_loop_s", f"closed loop incl. build (s), {case['days']:g} d", loop_limit),
                ("peak_rss_mb", "peak RSS of a case process (MB)", TARGETS["peak_rss_mb"])):
            at_most(f"{pre}{label}", case[key], limit)
        if comp is not None:
            for m in ("dp_numpy", "pulp_highs", "pulp_cbc"):
                r = comp["ratio_median_time"].get(m)
                t = TARGETS[f"ratio_{m}"]
                add(f"{pre}ratio median time {m} / shipped", r, f">= {t:g}",
                    None if r is None else bool(r >= t))
    q = result.get("quality")
    if q is not None:
        for k, v in q["checks"].items():
            add(f"quality (1 day): {k}", v, "true", bool(v))
    return out


def json_ready(obj: Any) -> Any:
    """NaN and infinities as None (strict JSON), numpy scalars as Python numbers."""
    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
