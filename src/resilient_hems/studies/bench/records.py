"""One solve of one horizon by one method, scored by replaying its decisions through the
controller model, and the statistics over many of them."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from resilient_hems.control.mpc.problem import (
    ControllerModel,
    HorizonInputs,
    Plan,
    objective,
    simulate_model,
)
from resilient_hems.messages import SolveStatus
from resilient_hems.studies.bench.options import GUARANTEE_REL_GAP


@dataclass
class SolveRecord:
    """One solve of one horizon by one method; ``objective`` is the replayed J."""

    time_s: float
    status: SolveStatus
    objective: float = float("nan")
    feasible: bool = False
    gap: float | None = None  # the solver's proven gap at exit (None: not reported)
    bound: float | None = None  # the solver's dual bound
    build_s: float = 0.0  # modelling-layer build, included in time_s
    solver_objective: float | None = None
    gap_vs_bound: float | None = None  # (objective - best bound) / |best bound|
    gap_vs_best: float | None = None  # (objective - best J found) / |best J found|
    info: dict[str, float] = field(default_factory=dict)


def replay(
    model: ControllerModel, inp: HorizonInputs, u_fr: np.ndarray, u_s: np.ndarray,
    gamma: np.ndarray,
) -> tuple[float, bool]:
    """J of the on/off decisions (and fast-charge choices) replayed through the model."""
    u_fr, u_s = np.round(u_fr), np.round(u_s)
    g, t, e, ok = simulate_model(model, inp, u_fr, u_s, np.asarray(gamma) > 1.0 + 1e-6)
    return objective(model, u_s, g, t, e), bool(ok.all())


def percentile(x: np.ndarray, q: float) -> float | None:
    return float(np.percentile(x, q)) if x.size else None


def plan_record(model: ControllerModel, inp: HorizonInputs, plan: Plan,
                 elapsed: float) -> SolveRecord:
    rec = SolveRecord(time_s=elapsed, status=plan.status)
    if np.all(np.isfinite(plan.u_fr)):
        rec.objective, rec.feasible = replay(model, inp, plan.u_fr, plan.u_s, plan.gamma)
    bound = plan.info.get("dual_bound")
    if bound is not None and math.isfinite(bound):
        rec.bound = float(bound)
        rec.gap = float(plan.gap)
    if "highs_objective" in plan.info:
        rec.solver_objective = float(plan.info["highs_objective"])
    return rec


def timed(fn: Callable[[], Plan]) -> tuple[Plan, float]:
    t0 = time.perf_counter()
    plan = fn()
    return plan, time.perf_counter() - t0


def best_bound(*recs: SolveRecord | None) -> float | None:
    bounds = [r.bound for r in recs if r is not None and r.bound is not None
              and math.isfinite(r.bound)]
    return max(bounds) if bounds else None


def best_objective(*recs: SolveRecord) -> float | None:
    js = [r.objective for r in recs if r.feasible and math.isfinite(r.objective)]
    return min(js) if js else None


def gap_vs(obj: float, bound: float | None) -> float | None:
    if bound is None or not math.isfinite(obj):
        return None
    return (obj - bound) / max(abs(bound), 1e-9)


def record_stats(recs: list[SolveRecord], ref_obj: list[float]) -> dict[str, Any]:
    t = np.array([r.time_s for r in recs])
    b = np.array([r.build_s for r in recs])
    gaps = np.array([r.gap for r in recs if r.gap is not None], dtype=float)
    gvb = np.array([r.gap_vs_bound for r in recs if r.gap_vs_bound is not None], dtype=float)
    gbest = np.array([r.gap_vs_best for r in recs if r.gap_vs_best is not None], dtype=float)
    worse = sum(
        1 for r, o in zip(recs, ref_obj, strict=True)
        if not (math.isfinite(r.objective) and r.feasible)
        or r.objective > o + 1e-6 * max(abs(o), 1.0)
    )
    return {
        "n": len(recs),
        "time_median_s": percentile(t, 50),
        "time_p95_s": percentile(t, 95),
        "time_max_s": float(t.max()) if t.size else None,
        "build_median_s": percentile(b, 50),
        "solver_gap_median": percentile(gaps, 50),
        "solver_gap_max": float(gaps.max()) if gaps.size else None,
        "n_time_limit": sum(r.status is SolveStatus.TIME_LIMIT for r in recs),
        "n_no_solution": sum(not math.isfinite(r.objective) for r in recs),
        "gap_vs_bound_median": percentile(gvb, 50),
        "gap_vs_bound_max": float(gvb.max()) if gvb.size else None,
        "n_proven_within_guarantee": int((gvb <= GUARANTEE_REL_GAP).sum()),
        "gap_vs_best_median": percentile(gbest, 50),
        "gap_vs_best_max": float(gbest.max()) if gbest.size else None,
        "n_worse_than_shipped": worse,
    }
