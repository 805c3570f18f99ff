"""Sampled horizons of a recorded closed loop solved by every method, and the 1-day quality
check against the reference."""

from __future__ import annotations

import multiprocessing
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.factory import cold_solve, resolve
from resilient_hems.control.mpc.controller import Solve
from resilient_hems.control.mpc.dp import solve_dp
from resilient_hems.control.mpc.milp import MILPOptions, MILPSolver
from resilient_hems.control.mpc.problem import (
    ControllerModel,
    HorizonInputs,
    Plan,
    controller_model,
)
from resilient_hems.exogenous import Exogenous
from resilient_hems.messages import SolveStatus
from resilient_hems.sim.loop import Progress
from resilient_hems.studies.bench.cases import CaseSpec, grid_label, solver_label
from resilient_hems.studies.bench.environment import quiet_stdout
from resilient_hems.studies.bench.options import FINE_GRID, GUARANTEE_REL_GAP, BenchOptions
from resilient_hems.studies.bench.pulp_model import solve_pulp
from resilient_hems.studies.bench.records import (
    SolveRecord,
    best_bound,
    best_objective,
    gap_vs,
    percentile,
    plan_record,
    record_stats,
    timed,
)


def horizon_at(exo: Exogenous, ts: pd.DataFrame, k: int, n: int) -> HorizonInputs:
    """The inputs of step k of a recorded closed loop (its measured state, perfect forecast):
    what its controller solved."""
    return HorizonInputs(
        t_fr0_c=float(ts["measured_t_fr_c"].iloc[k]),
        e_bat0_wh=float(ts["measured_e_bat_wh"].iloc[k]),
        pv_wh=exo.pv_wh[k:k + n],
        t_house_c=exo.t_house_c[k:k + n],
        secondary_wh=exo.secondary_wh[k:k + n],
    )


def reference_solve(model: ControllerModel, inp: HorizonInputs, start: Plan | None,
                    opts: BenchOptions) -> SolveRecord:
    """HiGHS to ``ref_gap`` in ``ref_limit_s`` from the given plan (fresh model each time)."""
    with quiet_stdout():
        milp = MILPSolver(model, MILPOptions(mip_rel_gap=opts.ref_gap,
                                             time_limit_s=opts.ref_limit_s,
                                             threads=opts.threads))
    plan, elapsed = timed(lambda: milp.solve(inp, start=start))
    rec = plan_record(model, inp, plan, elapsed)
    rec.build_s = milp.build_time_s
    return rec


def _better_start(*plans: Plan) -> Plan | None:
    """The optimal-status plan with the lowest J (a MIP start), if any."""
    ok = [p for p in plans if p.status is SolveStatus.OPTIMAL and np.all(np.isfinite(p.u_fr))]
    return min(ok, key=lambda p: p.objective) if ok else None


_LP: dict[ControllerModel, MILPSolver] = {}


def lp_relaxation(model: ControllerModel, inp: HorizonInputs) -> SolveRecord:
    """HiGHS's LP relaxation of the horizon's MILP (in place, built once per model): the
    time and the bound only, there is no plan (``objective`` stays NaN)."""
    if model not in _LP:
        with quiet_stdout():
            _LP[model] = MILPSolver(model, MILPOptions(time_limit_s=60.0, threads=1))
        _LP[model].highs.setOptionValue("solve_relaxation", True)
    plan, elapsed = timed(lambda: _LP[model].solve(inp))
    value = plan.info.get("highs_objective")
    return SolveRecord(time_s=elapsed, status=plan.status, solver_objective=value,
                       bound=value if plan.status is SolveStatus.OPTIMAL else None)


def _numpy_solve(cfg: ScenarioConfig) -> Solve:
    """The solver before the compiled kernels, cold, for the scenario's weights and model."""
    return cold_solve(resolve(cfg.updated(controller={"solver": "dp_numpy"}), "mpc"))


def solve_sample(model: ControllerModel, inp: HorizonInputs, shipped: Solve, opts: BenchOptions,
                 methods: Sequence[str] = (), numpy_dp: Solve | None = None
                 ) -> dict[str, SolveRecord]:
    """One horizon solved by the shipped solver, the DP on FINE_GRID, HiGHS to ``ref_gap``
    from the better of those two plans, and the given methods (PuLP on HiGHS and CBC, the
    numpy DP ``numpy_dp``, HiGHS's LP relaxation); each record carries its gap to the best
    HiGHS dual bound and to the best J any of them found."""
    plan, elapsed = timed(lambda: shipped(inp))
    a = plan_record(model, inp, plan, elapsed)
    fine_plan, fine_t = timed(lambda: solve_dp(model, inp, FINE_GRID))
    fine = plan_record(model, inp, fine_plan, fine_t)
    ref = reference_solve(model, inp, _better_start(plan, fine_plan), opts)
    rows = {"shipped": a, "dp_fine": fine, "reference": ref}
    if "pulp_highs" in methods:
        rows["pulp_highs"] = solve_pulp(model, inp, "highs", opts.limit_s, opts.mip_rel_gap,
                                        opts.threads)
    if "pulp_cbc" in methods:
        rows["pulp_cbc"] = solve_pulp(model, inp, "cbc", opts.limit_s, opts.mip_rel_gap,
                                      opts.threads)
    if "dp_numpy" in methods and numpy_dp is not None:
        numpy_plan, numpy_t = timed(lambda: numpy_dp(inp))
        rows["dp_numpy"] = plan_record(model, inp, numpy_plan, numpy_t)
    if "highs_lp" in methods:
        rows["highs_lp"] = lp_relaxation(model, inp)
    bound = _highs_bound(rows)
    best = best_objective(*rows.values())
    for r in rows.values():
        r.gap_vs_bound = gap_vs(r.objective, bound)
        r.gap_vs_best = gap_vs(r.objective, best)
    return rows


def _highs_bound(rows: dict[str, SolveRecord]) -> float | None:
    """The best dual bound HiGHS proved on the horizon (the reference run and (b))."""
    return best_bound(rows["reference"], rows.get("pulp_highs"))


def _sample_entry(k: int, inp: HorizonInputs, rows: dict[str, SolveRecord]) -> dict[str, Any]:
    return {"step": k, "t_fr0_c": inp.t_fr0_c, "e_bat0_wh": inp.e_bat0_wh,
            "best_bound": _highs_bound(rows),
            "best_objective": best_objective(*rows.values()),
            **{key: asdict(r) for key, r in rows.items()}}


def _solve_steps(model: ControllerModel, exo: Exogenous, ts: pd.DataFrame, steps: list[int],
                 shipped: Solve, opts: BenchOptions, methods: Sequence[str],
                 progress: Progress | None, numpy_dp: Solve | None = None
                 ) -> tuple[dict[str, list[SolveRecord]], list[dict[str, Any]]]:
    """:func:`solve_sample` on the given steps of a recorded loop: the records per method
    and the JSON entry per sample."""
    recs: dict[str, list[SolveRecord]] = {
        m: [] for m in ("shipped", "dp_fine", "reference", *methods)}
    samples = []
    for i, k in enumerate(steps):
        inp = horizon_at(exo, ts, k, model.n)
        rows = solve_sample(model, inp, shipped, opts, methods, numpy_dp)
        for key, r in rows.items():
            recs[key].append(r)
        samples.append(_sample_entry(k, inp, rows))
        if progress is not None:
            progress(i + 1, len(steps))
    return recs, samples


def compare_on_sample(
    name: str, spec: CaseSpec, run: dict[str, Any], exo: Exogenous, opts: BenchOptions,
    methods: Sequence[str], progress: Progress | None = None,
) -> dict[str, Any]:
    """(a) shipped vs (b) PuLP + HiGHS vs (c) PuLP + CBC on every ``sample_every``-th
    horizon of a recorded closed loop, each scored against the best HiGHS dual bound and
    the best J found."""
    cfg, ts = spec.cfg, run["ts"]
    model = controller_model(cfg)
    # sampled horizons do not follow each other: no warm start from the previous sample
    shipped = cold_solve(spec.run)
    steps = list(range(0, len(ts), opts.sample_every))
    recs, samples = _solve_steps(model, exo, ts, steps, shipped, opts, methods, progress,
                                 _numpy_solve(cfg))
    shipped_obj = [r.objective for r in recs["shipped"]]
    stats = {key: record_stats(v, shipped_obj) for key, v in recs.items()}
    a_med = stats["shipped"]["time_median_s"]
    ratios = {
        m: (stats[m]["time_median_s"] / a_med) if a_med else None for m in methods
    }
    return {
        "case": name,
        "solver_shipped": solver_label(spec),
        "sample_every": opts.sample_every,
        "steps": steps,
        "limit_s": opts.limit_s,
        "mip_rel_gap": opts.mip_rel_gap,
        "reference": {"mip_rel_gap": opts.ref_gap, "time_limit_s": opts.ref_limit_s,
                      "start": "the better of the shipped and the FINE_GRID DP plan"},
        "stats": stats,
        "ratio_median_time": ratios,
        "samples": samples,
    }


# ---- quality check on one day ----------------------------------------------------------


def quality_check(
    cfg1: ScenarioConfig, shipped: dict[str, Any], reference: dict[str, Any], exo: Exogenous,
    opts: BenchOptions, progress: Progress | None = None,
) -> dict[str, Any]:
    """Closed-loop agreement with the reference loop, and sampled shipped solves against
    the best J found and HiGHS's dual bound (the measured guarantee)."""
    days = cfg1.simulation.days
    step_h = cfg1.simulation.step_s / 3600.0
    m_s, m_r = shipped["summary"], reference["summary"]
    dv = abs(m_s["fridge_violation_h_per_day"] - m_r["fridge_violation_h_per_day"])
    ds = abs(m_s["secondary_not_served_pct"] - m_r["secondary_not_served_pct"])
    viol_tol = step_h / days + 1e-9
    # one secondary step is 100 / (steps with demand) percentage points: 1.1 pp on day 1,
    # so "within 1 %" is read as 1 pp or one step, whichever is larger
    wanted = int((shipped["ts"]["secondary_demand_wh"] > 0).sum())
    step_pp = 100.0 / wanted if wanted else 0.0
    sec_tol = max(1.0, step_pp) + 1e-9
    model = controller_model(cfg1)
    solver = cold_solve(resolve(cfg1, "mpc"))
    ts = shipped["ts"]
    steps = list(range(0, len(ts), opts.quality_every))
    recs, samples = _solve_steps(model, exo, ts, steps, solver, opts, (), progress)
    shipped_recs = recs["shipped"]
    g = np.array([r.gap_vs_best for r in shipped_recs if r.gap_vs_best is not None])
    gb = np.array([r.gap_vs_bound for r in shipped_recs if r.gap_vs_bound is not None])
    return {
        "days": days,
        "reference_method": "",
        "guarantee_rel_gap": GUARANTEE_REL_GAP,
        "best_method": f"best of the DP on FINE_GRID and HiGHS mip_rel_gap {opts.ref_gap:g}, "
                       f"{opts.ref_limit_s:g} s, started from the better of the two DP plans",
        "closed_loop": {
            "shipped": {k: m_s[k] for k in ("fridge_violation_h_per_day",
                                            "secondary_not_served_pct", "solve_time_median_s")},
            "reference": {k: m_r[k] for k in ("fridge_violation_h_per_day",
                                              "secondary_not_served_pct",
                                              "solve_time_median_s")},
            "fridge_violation_diff_h_per_day": dv,
            "fridge_violation_tol_h_per_day": viol_tol,
            "secondary_not_served_diff_pct": ds,
            "secondary_not_served_diff_steps": round(ds / step_pp) if step_pp else 0,
            "secondary_not_served_tol_pct": sec_tol,
        },
        "objective_gap": {
            "n_samples": len(steps),
            "median": percentile(g, 50),
            "p95": percentile(g, 95),
            "max": float(g.max()) if g.size else None,
            "vs_bound_median": percentile(gb, 50),
            "vs_bound_max": float(gb.max()) if gb.size else None,
            "n_proven_within_guarantee": int((gb <= GUARANTEE_REL_GAP).sum()),
            "n_reference_proven": sum(s["reference"]["status"] == "optimal" for s in samples),
        },
        "checks": {
            "fridge_violation_match": bool(dv <= viol_tol),
            "secondary_not_served_match": bool(ds <= sec_tol),
            "objective_within_guarantee": bool(
                g.size == len(steps) and g.size > 0 and g.max() <= GUARANTEE_REL_GAP),
        },
        "samples": samples,
    }


# ---- every closed-loop solve against the finer grid -------------------------------------


@dataclass(frozen=True)
class _Check:
    """What one solve's check found: the finer grid's J and, if asked, HiGHS's bound."""

    fine_objective: float | None
    fine_time_s: float
    bound: float | None = None
    highs_status: str | None = None
    highs_time_s: float | None = None
    highs_objective: float | None = None  # its incumbent, replayed through the model


_WORKER_MILP: dict[tuple[ControllerModel, float], MILPSolver] = {}


def _check_one(model: ControllerModel, inp: HorizonInputs, certify_limit_s: float | None
               ) -> _Check:
    """The finer DP at this state, then (if asked) HiGHS from its plan for a dual bound.
    Runs in worker processes: one in-place MILP per process and model."""
    fine, elapsed = timed(lambda: solve_dp(model, inp, FINE_GRID))
    fine_j = fine.objective if fine.status is SolveStatus.OPTIMAL else None
    if certify_limit_s is None:
        return _Check(fine_j, elapsed)
    key = (model, certify_limit_s)
    if key not in _WORKER_MILP:
        with quiet_stdout():
            _WORKER_MILP[key] = MILPSolver(model, MILPOptions(
                mip_rel_gap=GUARANTEE_REL_GAP, time_limit_s=certify_limit_s, threads=1))
    plan, t_highs = timed(lambda: _WORKER_MILP[key].solve(
        inp, start=fine if fine.status is SolveStatus.OPTIMAL else None))
    bound = plan.info.get("dual_bound")
    incumbent = plan_record(model, inp, plan, t_highs)
    return _Check(fine_j, elapsed, float(bound) if bound is not None else None, plan.status,
                  t_highs, incumbent.objective if incumbent.feasible else None)


def every_solve_check(name: str, spec: CaseSpec, run: dict[str, Any], exo: Exogenous,
                      opts: BenchOptions, progress: Progress | None = None) -> dict[str, Any]:
    """Every ``check_every``-th solve of a recorded closed loop (all by default): the J the
    controller's own solve reached (warm-started, as it ran) against the DP on FINE_GRID
    solved cold at the same measured state, and, with ``opts.certify_limit_s``, against
    the dual bound HiGHS proves for that state in that time (started from the finer DP's
    plan, asked for the guarantee's gap).

    The finer grid covers every solve where the HiGHS comparison covers samples, but it is
    an approximation too, so that part is a check, not a proof; the HiGHS bound is a proof:
    a solve is *certified* when its J is within the guarantee of the bound. Solves above
    the guarantee against the finer DP, and solves not certified, are listed by step."""
    model = controller_model(spec.cfg)
    ts = run["ts"]
    used = (ts["source"].astype(str) == "mpc").to_numpy()
    steps = [k for k in range(0, len(ts), opts.check_every) if used[k]]
    shipped_j = {k: float(ts["objective"].iloc[k]) for k in steps}
    inputs = [horizon_at(exo, ts, k, model.n) for k in steps]
    checks: dict[int, _Check] = {}
    if opts.check_jobs > 1:
        ctx = multiprocessing.get_context("spawn")  # no fork under rich's refresh thread
        with ProcessPoolExecutor(opts.check_jobs, mp_context=ctx) as pool:
            futures = {pool.submit(_check_one, model, inp, opts.certify_limit_s): k
                       for k, inp in zip(steps, inputs, strict=True)}
            for i, fut in enumerate(as_completed(futures)):
                checks[futures[fut]] = fut.result()
                if progress is not None:
                    progress(i + 1, len(steps))
    else:
        for i, (k, inp) in enumerate(zip(steps, inputs, strict=True)):
            checks[k] = _check_one(model, inp, opts.certify_limit_s)
            if progress is not None:
                progress(i + 1, len(steps))
    return _every_solve_summary(name, opts, int(used.sum()), steps, shipped_j, checks)


def _every_solve_summary(name: str, opts: BenchOptions, n_solves: int, steps: list[int],
                         shipped_j: dict[int, float], checks: dict[int, _Check]
                         ) -> dict[str, Any]:
    rows = []
    for k in steps:
        c = checks[k]
        rows.append({"step": k, "objective": shipped_j[k], "fine_objective": c.fine_objective,
                     "gap_vs_fine": gap_vs(shipped_j[k], c.fine_objective),
                     "bound": c.bound, "gap_vs_bound": gap_vs(shipped_j[k], c.bound),
                     "highs_status": c.highs_status, "highs_objective": c.highs_objective,
                     "gap_vs_highs": gap_vs(shipped_j[k], c.highs_objective)})
    g = np.array([r["gap_vs_fine"] for r in rows if r["gap_vs_fine"] is not None])
    worst = sorted((r for r in rows if r["gap_vs_fine"] is not None),
                   key=lambda r: -r["gap_vs_fine"])
    out: dict[str, Any] = {
        "case": name,
        "check_every": opts.check_every,
        "reference": grid_label(FINE_GRID),
        "n_solves": n_solves,
        "n_checked": len(steps),
        "n_compared": int(g.size),
        "gap_median": percentile(g, 50),
        "gap_p95": percentile(g, 95),
        "gap_max": float(g.max()) if g.size else None,
        "n_better_than_fine": int((g < -1e-9).sum()),
        "n_above_guarantee": int((g > GUARANTEE_REL_GAP).sum()),
        "above_guarantee": [r for r in worst if r["gap_vs_fine"] > GUARANTEE_REL_GAP],
        "worst": worst[:10],
        "fine_time_median_s": percentile(np.array([checks[k].fine_time_s for k in steps]), 50),
        "certify_limit_s": opts.certify_limit_s,
    }
    if opts.certify_limit_s is not None:
        gb = np.array([r["gap_vs_bound"] for r in rows if r["gap_vs_bound"] is not None])
        uncertified = sorted((r for r in rows if r["gap_vs_bound"] is None
                              or r["gap_vs_bound"] > GUARANTEE_REL_GAP),
                             key=lambda r: -(r["gap_vs_bound"] or np.inf))
        gh = np.array([r["gap_vs_highs"] for r in rows if r["gap_vs_highs"] is not None])
        out.update({
            "n_certified": len(rows) - len(uncertified),
            "n_highs_better": int((gh > 1e-6).sum()),
            "gap_vs_highs_max": float(gh.max()) if gh.size else None,
            "certified_gap_median": percentile(gb, 50),
            "certified_gap_max": float(gb.max()) if gb.size else None,
            "not_certified": uncertified,
            "highs_time_median_s": percentile(np.array(
                [checks[k].highs_time_s for k in steps]), 50),
        })
    return out
