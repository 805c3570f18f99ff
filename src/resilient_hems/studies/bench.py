"""The benchmark behind ``hems bench``: how fast the MPC is, how good its decisions are, how
much memory a run takes, and how the same problem fares through a general modelling layer.

Cases (closed loops on the paper's Irma week, system A, ``days`` long):

* ``mpc``: the default MPC as shipped (priority weights, ``controller.solver``);
* ``mpc_paper``: the paper's formulation exactly (its weights, its lossless controller
  model), same solver;
* ``baseline``: the rule-based controller, for scale;
* ``quality``: a 1-day case (the first day) with the shipped MPC and a reference MPC that
  solves the same objective much more exactly (:class:`ReferenceSolve`: the dynamic
  programme on a grid 4x finer in the states, :data:`FINE_GRID`, then HiGHS to
  ``ref_gap`` = 0.01 % in ``ref_loop_limit_s`` from that plan, keeping the better plan;
  with ``reference="dp_fine"``, as in ``--quick``, the fine DP alone). Their closed-loop
  metrics must agree within one 10-min step of fridge violation and one percentage point
  (or one step, if larger: 1.1 pp on one day) of secondary not served. On a sample of the
  shipped solves HiGHS is run to ``ref_gap`` in ``ref_limit_s`` from the shipped plan; its
  dual bound is a valid lower bound of the optimum, so ``(J_shipped - bound) / abs(bound)``
  is a proven upper bound of that solve's relative gap. The stated guarantee checked is
  :data:`GUARANTEE_REL_GAP` (1 %).
* ``pulp_highs`` / ``pulp_cbc``: for every MPC case, a fixed sample of horizons (every
  ``sample_every``-th step, the states taken from the shipped closed loop so that all
  solvers see the same problem) is solved (a) by the shipped solver, (b) by the same MILP
  rebuilt from scratch every step in PuLP and solved by HiGHS, (c) the same PuLP model on
  CBC, each with ``limit_s`` and a 1 % gap. Every solution is replayed through
  ``simulate_model`` and scored by ``objective`` so the objectives are comparable, and each
  is compared with the best HiGHS dual bound of that horizon (the reference run and (b)).
  The figure is the ratio of median per-solve times, (b)/(a) and (c)/(a).

Each closed-loop case runs in a fresh Python process (one at a time, so timings do not
compete), which reports its own peak resident memory: the memory of one sweep worker.

Gaps as the solvers report them: HiGHS (primal - dual) / abs(primal), CBC (primal - dual)
/ abs(dual). ``gap_vs_bound`` is always (replayed J - best dual bound) / abs(bound).
"""

from __future__ import annotations

import math
import os
import pickle
import platform
import re
import resource
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.factory import make_controller
from resilient_hems.control.mpc.dp import DPGrid, solve_dp
from resilient_hems.control.mpc.milp import MILPOptions, MILPSolver
from resilient_hems.control.mpc.problem import (
    ControllerModel,
    HorizonInputs,
    Plan,
    controller_model,
    objective,
    simulate_model,
)
from resilient_hems.exogenous import Exogenous, build_exogenous
from resilient_hems.metrics import run_metrics
from resilient_hems.sim.loop import Progress, run_closed_loop

CASES = ("mpc", "mpc_paper", "baseline", "quality", "pulp_highs", "pulp_cbc")
"""The default cases."""

EXTRA_CASES = ("mpc_hybrid",)
"""Cases run only when named: ``mpc_hybrid`` is the default MPC with solver = "hybrid"
(the DP's plan as MIP start, HiGHS proves the 1 % gap or stops at its time limit)."""

KNOWN_CASES = CASES + EXTRA_CASES

MPC_CASES = {"mpc": {}, "mpc_paper": {"weights": "paper", "controller_model": "paper"},
             "mpc_hybrid": {"solver": "hybrid"}}
"""The closed-loop MPC cases and their ``controller`` overrides."""

COMPARED = ("mpc", "mpc_paper")
"""The MPC cases whose sampled horizons are solved by (b), (c) and the HiGHS reference."""

GUARANTEE_REL_GAP = 0.01
"""Stated optimality guarantee of a shipped solve: (J - J_best) / |J_best| <= 1 %, where
J_best is the best plan any method finds for that horizon (the DP on FINE_GRID, HiGHS to
0.01 % from the better start, (b) and (c)); where HiGHS's dual bound closes, J_best is
proven optimal to 0.01 % and the gap is a proven one."""

_SHIPPED = DPGrid()
FINE_GRID = replace(_SHIPPED, t_step_c=_SHIPPED.t_step_c / 2, e_step_wh=_SHIPPED.e_step_wh / 2,
                    t_coarse_step_c=_SHIPPED.t_coarse_step_c / 2,
                    tube_half_width_wh=2 * _SHIPPED.tube_half_width_wh)
"""Reference grid: half the shipped spacing in both states (4x the cells), coarse part too,
and a tube twice as wide."""

TARGETS = {
    "solve_time_p95_s": 0.1,
    "solve_time_max_s": 1.0,
    "closed_loop_s": 30.0,
    "ratio_pulp_highs": 10.0,
    "ratio_pulp_cbc": 30.0,
    "peak_rss_mb": 300.0,
}
"""The issue's targets for the default MPC (priority weights, size A, Irma week)."""

ProgressFactory = Callable[[str, int], Progress]


@dataclass(frozen=True)
class BenchOptions:
    """What to run. ``quick`` settings (for CI) come from :func:`quick_options`."""

    days: int = 7
    cases: tuple[str, ...] = CASES
    sample_every: int = 36  # steps between sampled horizons for (b)/(c)
    limit_s: float = 5.0  # per-solve time limit of (b) and (c)
    mip_rel_gap: float = 0.01  # gap of (b) and (c)
    ref_gap: float = 1e-4  # gap asked of the HiGHS reference
    ref_limit_s: float = 20.0  # time limit of the HiGHS reference on sampled horizons
    ref_loop_limit_s: float = 5.0  # its limit per step of the 1-day reference closed loop
    quality_every: int = 12  # steps between the 1-day solves checked against the bound
    threads: int = 1  # solver threads of (b), (c) and the reference
    reference: str = "milp"  # 1-day reference loop: "milp" (fine DP + HiGHS) or "dp_fine"
    isolate: bool = True  # each closed loop in a fresh process (peak RSS per case)
    quick: bool = False

    def __post_init__(self) -> None:
        unknown = [c for c in self.cases if c not in KNOWN_CASES]
        if unknown:
            raise ValueError(
                f"unknown bench case(s) {', '.join(unknown)}; "
                f"choose from {', '.join(KNOWN_CASES)}"
            )
        if self.days < 1:
            raise ValueError(f"days must be >= 1, got {self.days}")
        for name in ("sample_every", "quality_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.reference not in ("milp", "dp_fine"):
            raise ValueError(f"reference must be 'milp' or 'dp_fine', got {self.reference!r}")
        for name in ("limit_s", "ref_limit_s", "ref_loop_limit_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")


def quick_options(**overrides: Any) -> BenchOptions:
    """Settings for CI: one day, a few samples, short limits."""
    base = {"days": 1, "sample_every": 72, "limit_s": 1.0, "ref_limit_s": 1.0,
            "quality_every": 72, "reference": "dp_fine", "quick": True}
    return BenchOptions(**{**base, **overrides})


def parse_cases(text: str | None) -> tuple[str, ...]:
    """``"mpc,baseline"`` -> ("mpc", "baseline"); empty or None -> all cases."""
    if not text:
        return CASES
    cases = tuple(c.strip() for c in text.split(",") if c.strip())
    unknown = [c for c in cases if c not in KNOWN_CASES]
    if unknown:
        raise ValueError(
            f"unknown bench case(s) {', '.join(unknown)}; choose from {', '.join(KNOWN_CASES)}"
        )
    return cases or CASES


# ---- environment ----------------------------------------------------------------------


def _version(dist: str) -> str | None:
    try:
        return version(dist)
    except PackageNotFoundError:
        return None


def cbc_version() -> str | None:
    """Version of the CBC binary PuLP ships (from its banner), or None."""
    try:
        import pulp

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            path = pulp.PULP_CBC_CMD().path
        out = subprocess.run([path], input="quit\n", capture_output=True, text=True,
                             timeout=10, check=False).stdout
    except Exception:
        return None
    found = re.search(r"Version:\s*(\S+)", out)
    return found.group(1) if found else None


def environment() -> dict[str, Any]:
    """Commit, machine and versions."""
    here = Path(__file__).resolve().parent

    def git(*args: str) -> str | None:
        try:
            res = subprocess.run(["git", *args], cwd=here, capture_output=True, text=True,
                                 timeout=10, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return res.stdout.strip() if res.returncode == 0 else None

    status = git("status", "--porcelain")
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = None
    import highspy

    try:
        with _quiet_stdout():
            h = highspy.Highs()
        highs = f"{h.version()} ({h.githash()})"
    except Exception:
        highs = None
    return {
        "commit": git("rev-parse", "HEAD"),
        "worktree_dirty": None if status is None else bool(status),
        "machine": {
            "cpu_count": os.cpu_count(),
            "cpus_available": affinity,
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
        },
        "versions": {
            "resilient-hems": _version("resilient-hems"),
            "highspy": _version("highspy"),
            "highs": highs,
            "pulp": _version("pulp"),
            "cbc": cbc_version(),
            "numpy": _version("numpy"),
            "scipy": _version("scipy"),
            "pandas": _version("pandas"),
        },
    }


def peak_rss_mb() -> float:
    """Peak resident memory of this process [MB]."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 1024.0


@contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence fd 1 (HiGHS prints its banner there on creation, before options apply)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


# ---- the same MILP through PuLP --------------------------------------------------------


@dataclass
class PulpMILP:
    """The MPC's MILP as a PuLP problem, variables per step (see :func:`build_pulp_milp`)."""

    problem: Any
    u_fr: list[Any]
    u_s: list[Any]
    g_plus: list[Any]
    g_minus: list[Any]
    t_fr: list[Any]
    e_bat: list[Any]


def build_pulp_milp(model: ControllerModel, inp: HorizonInputs) -> PulpMILP:
    """The MILP of ``control.mpc.milp`` built from scratch in PuLP: same variables
    (u_fr, u_s binary; Gamma+, Gamma-, g, zeta, T, E, f), constraints and objective."""
    import pulp

    n, unit, w, tw = model.n, model.charge_unit_wh, model.weights, model.time_weights
    prob = pulp.LpProblem("hems_mpc", pulp.LpMinimize)
    # PuLP >= 3.3 attaches variables to the problem (direct LpVariable is deprecated)
    var = getattr(prob, "add_variable", pulp.LpVariable)
    pv = np.asarray(inp.pv_wh, dtype=float)[:n]
    sec = np.asarray(inp.secondary_wh, dtype=float)[:n]
    th = np.asarray(inp.t_house_c, dtype=float)[:n]
    g_minus_max = min(-model.gamma_min, model.discharge_max_wh / unit)
    u_fr = [var(f"u_fr_{k}", 0, 1, cat=pulp.LpInteger) for k in range(n)]
    u_s = [var(f"u_s_{k}", 0, 1 if sec[k] > 0 else 0, cat=pulp.LpInteger) for k in range(n)]
    gp = [var(f"gp_{k}", 0, model.gamma_max) for k in range(n)]
    gm = [var(f"gm_{k}", 0, g_minus_max) for k in range(n)]
    g = [var(f"g_{k}", 0, max(float(pv[k]), 0.0)) for k in range(n)]
    zeta = [var(f"zeta_{k}", 0) for k in range(n)]
    t = [var(f"t_{k}", model.t_lo_c) for k in range(n)]
    e = [var(f"e_{k}", model.e_lo_wh, model.e_hi_wh) for k in range(n)]
    f = [var(f"f_{k}", 0) for k in range(n)]
    terms = []
    for k in range(n):
        terms += [
            (zeta[k], w.zeta * tw[k]),
            (e[k], -w.battery),
            (gp[k], w.gamma),
            (gm[k], -w.gamma),
            (f[k], w.fast),
            (u_s[k], -w.secondary * tw[k]),
        ]
    prob += pulp.LpAffineExpression(terms)
    a, b, d = model.fridge_a, model.fridge_b_on_c, model.fridge_d
    for k in range(n):
        if k == 0:
            prob += t[0] - b * u_fr[0] == d * th[0] + a * inp.t_fr0_c, f"fridge_{k}"
            e_prev: Any = float(inp.e_bat0_wh)
        else:
            prob += t[k] - a * t[k - 1] - b * u_fr[k] == d * th[k], f"fridge_{k}"
            e_prev = e[k - 1]
        prob += (
            e[k] - e_prev - model.eta_charge * unit * gp[k] + unit / model.eta_discharge * gm[k]
            == 0,
            f"battery_{k}",
        )
        prob += (
            model.fridge_energy_wh / model.eta_inverter * u_fr[k]
            + sec[k] / model.eta_inverter * u_s[k]
            + unit * gp[k] - unit * gm[k] - g[k] == 0,
            f"energy_{k}",
        )
        prob += t[k] - zeta[k] <= model.t_hi_c, f"band_{k}"
        prob += f[k] - gp[k] >= -1.0, f"fast_{k}"
    return PulpMILP(prob, u_fr, u_s, gp, gm, t, e)


@dataclass
class SolveRecord:
    """One solve of one horizon by one method; ``objective`` is the replayed J."""

    time_s: float
    status: str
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


def _values(xs: list[Any]) -> np.ndarray:
    return np.array([np.nan if x.varValue is None else x.varValue for x in xs], dtype=float)


def solve_pulp(
    model: ControllerModel, inp: HorizonInputs, solver: str, time_limit_s: float,
    mip_rel_gap: float = 0.01, threads: int = 1,
) -> SolveRecord:
    """Build the PuLP model from scratch and solve it with ``solver`` ('highs' or 'cbc')."""
    import pulp

    t0 = time.perf_counter()
    pm = build_pulp_milp(model, inp)
    build_s = time.perf_counter() - t0
    rec: SolveRecord
    if solver == "highs":
        s = pulp.HiGHS(msg=False, gapRel=mip_rel_gap, timeLimit=time_limit_s, threads=threads)
        with _quiet_stdout():
            pm.problem.solve(s)
        elapsed = time.perf_counter() - t0
        rec = _highs_record(pm, elapsed)
    elif solver == "cbc":
        with tempfile.TemporaryDirectory(prefix="hems_cbc_") as tmp:
            log = Path(tmp) / "cbc.log"
            with warnings.catch_warnings():  # PuLP 3.3 deprecates its bundled CBC
                warnings.simplefilter("ignore", DeprecationWarning)
                s = pulp.PULP_CBC_CMD(msg=False, timeLimit=time_limit_s, gapRel=mip_rel_gap,
                                      threads=threads, logPath=str(log))
            pm.problem.solve(s)
            elapsed = time.perf_counter() - t0
            text = log.read_text() if log.exists() else ""
        rec = _cbc_record(pm, elapsed, text)
    else:
        raise ValueError(f"solver must be 'highs' or 'cbc', got {solver!r}")
    rec.build_s = build_s
    if rec.status in ("optimal", "time_limit") and np.all(np.isfinite(_values(pm.u_fr))):
        gamma = _values(pm.g_plus) - _values(pm.g_minus)
        rec.objective, rec.feasible = replay(model, inp, _values(pm.u_fr), _values(pm.u_s),
                                             gamma)
    return rec


def _highs_record(pm: PulpMILP, elapsed: float) -> SolveRecord:
    import highspy

    h = pm.problem.solverModel
    info = h.getInfo()
    status = h.getModelStatus()
    has = info.primal_solution_status == 2
    label = {
        highspy.HighsModelStatus.kOptimal: "optimal",
        highspy.HighsModelStatus.kTimeLimit: "time_limit" if has else "time_limit_no_solution",
        highspy.HighsModelStatus.kInfeasible: "infeasible",
    }.get(status, h.modelStatusToString(status))
    return SolveRecord(
        time_s=elapsed,
        status=label,
        gap=float(info.mip_gap) if has else None,
        bound=float(info.mip_dual_bound),
        solver_objective=float(info.objective_function_value) if has else None,
    )


def _cbc_record(pm: PulpMILP, elapsed: float, log: str) -> SolveRecord:
    import pulp

    result = re.search(r"Result - (.+)", log)
    text = result.group(1).strip() if result else ""
    has = pm.problem.sol_status in (pulp.LpSolutionOptimal, pulp.LpSolutionIntegerFeasible)
    if text.startswith("Optimal"):
        label = "optimal"
    elif "time" in text.lower():
        label = "time_limit" if has else "time_limit_no_solution"
    elif "infeasible" in text.lower():
        label = "infeasible"
    else:
        label = text or pulp.LpStatus[pm.problem.status]

    def number(pattern: str) -> float | None:
        found = re.search(pattern + r"\s*(-?[0-9.eE+-]+|inf|-inf)", log)
        try:
            return float(found.group(1)) if found else None
        except ValueError:
            return None

    obj = number(r"Objective value:")
    bound = number(r"Lower bound:")
    gap = number(r"Gap:")
    if label == "optimal" and gap is None:
        gap = 0.0 if bound is None or obj is None else abs(obj - bound) / max(abs(obj), 1e-9)
    return SolveRecord(time_s=elapsed, status=label, gap=gap, bound=bound,
                       solver_objective=obj if has else None)


# ---- closed-loop cases -----------------------------------------------------------------


def mpc_of(controller: Any) -> Any:
    """The MPC inside a controller (unwrapping supervisors): the object with ``solve``."""
    while not hasattr(controller, "solve") and hasattr(controller, "inner"):
        controller = controller.inner
    if not hasattr(controller, "solve"):
        raise TypeError(f"{type(controller).__name__} has no MPC solve")
    return controller


@dataclass(frozen=True)
class ReferenceSettings:
    """HiGHS settings of the reference solve."""

    mip_rel_gap: float = 1e-4
    time_limit_s: float = 20.0
    threads: int = 1


class ReferenceSolve:
    """A much more exact solve of the same objective: the DP on a fine grid, then HiGHS to
    ``mip_rel_gap`` in ``time_limit_s`` started from that plan; the better of the two
    (scored by replaying through ``simulate_model``) is returned. Its status is "optimal"
    when HiGHS's dual bound proves it within ``mip_rel_gap``, else "time_limit" with the
    gap to the bound."""

    def __init__(self, model: ControllerModel, grid: DPGrid, settings: ReferenceSettings):
        self.model, self.grid, self.settings = model, grid, settings
        self.milp: MILPSolver | None = None

    def __call__(self, inp: HorizonInputs) -> Plan:
        t0 = time.perf_counter()
        m, st = self.model, self.settings
        dp_plan = solve_dp(m, inp, self.grid)
        if self.milp is None:
            with _quiet_stdout():
                self.milp = MILPSolver(m, MILPOptions(mip_rel_gap=st.mip_rel_gap,
                                                      time_limit_s=st.time_limit_s,
                                                      threads=st.threads))
        hp = self.milp.solve(inp, start=dp_plan if dp_plan.status == "optimal" else None)
        best: tuple[float, str, Plan] | None = None
        for label, plan in (("dp_fine", dp_plan), ("milp", hp)):
            if not np.all(np.isfinite(plan.u_fr)):
                continue
            j, ok = replay(m, inp, plan.u_fr, plan.u_s, plan.gamma)
            if ok and (best is None or j < best[0]):
                best = (j, label, plan)
        bound = hp.info.get("dual_bound", float("nan"))
        if best is None:
            dp_plan.solve_time_s = time.perf_counter() - t0
            return dp_plan
        j, label, plan = best
        fast = np.asarray(plan.gamma) > 1.0 + 1e-6
        u_fr, u_s = np.round(plan.u_fr), np.round(plan.u_s)
        gamma, t, e, _ = simulate_model(m, inp, u_fr, u_s, fast)
        gap = (j - bound) / max(abs(bound), 1e-9) if math.isfinite(bound) else float("inf")
        return Plan(
            u_fr=u_fr, u_s=u_s, gamma=gamma, t_fr_c=t, e_bat_wh=e, objective=j,
            status="optimal" if gap <= st.mip_rel_gap * (1 + 1e-9) else "time_limit",
            gap=max(gap, 0.0), solve_time_s=time.perf_counter() - t0,
            info={"dual_bound": bound, "from_milp": float(label == "milp"),
                  "dp_fine_objective": dp_plan.objective},
        )


@dataclass(frozen=True)
class CaseSpec:
    """One closed loop: a scenario, a controller, and (optionally) a DP grid override."""

    name: str
    cfg: ScenarioConfig
    controller: str  # 'mpc' or 'baseline'
    grid: DPGrid | None = None  # replaces the MPC's solve by solve_dp on this grid
    reference: ReferenceSettings | None = None  # with grid: the reference solve below


def run_case(spec: CaseSpec, progress: Progress | None = None,
             exo: Exogenous | None = None) -> dict[str, Any]:
    """Build inputs and controller, run the closed loop; timings, the series, peak RSS."""
    t0 = time.perf_counter()
    if exo is None:
        exo = build_exogenous(spec.cfg)
    inputs_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    controller = make_controller(spec.cfg, spec.controller)
    if spec.grid is not None:
        mpc = mpc_of(controller)
        if spec.reference is not None:
            mpc.solve = ReferenceSolve(mpc.model, spec.grid, spec.reference)
        else:
            mpc.solve = partial(solve_dp, mpc.model, grid=spec.grid)
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ts = run_closed_loop(spec.cfg, controller, exo, progress)
    loop_s = time.perf_counter() - t0
    return {"ts": ts, "inputs_s": inputs_s, "build_s": build_s, "loop_s": loop_s,
            "peak_rss_mb": peak_rss_mb()}


_PROGRESS = "@@hems-bench-progress "


def _worker_main(argv: list[str]) -> int:
    """Entry point of a case process: ``python -m resilient_hems.studies.bench SPEC OUT``
    (pickled CaseSpec in, pickled result out; progress lines on stderr)."""
    payload = pickle.loads(Path(argv[0]).read_bytes())
    spec = CaseSpec(**{**payload, "cfg": ScenarioConfig.model_validate(payload["cfg"])})
    every = max(spec.cfg.simulation.n_steps // 100, 1)

    def report(k: int, total: int) -> None:
        if k % every == 0 or k == total:
            print(f"{_PROGRESS}{k} {total}", file=sys.stderr, flush=True)

    result = run_case(spec, report)
    result["peak_rss_mb"] = peak_rss_mb()
    tmp = Path(argv[1] + ".tmp")
    tmp.write_bytes(pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))
    os.replace(tmp, argv[1])
    return 0


def run_case_isolated(spec: CaseSpec, progress: Progress | None = None) -> dict[str, Any]:
    """:func:`run_case` in a fresh interpreter, so its peak RSS is the case's alone (what
    one sweep worker needs). A subprocess rather than multiprocessing: nothing depends on
    the caller's ``__main__`` being importable."""
    with tempfile.TemporaryDirectory(prefix="hems_bench_") as tmp:
        spec_path, out_path = Path(tmp) / "spec.pkl", Path(tmp) / "result.pkl"
        # the scenario goes as plain data and is validated again in the child
        payload = {"name": spec.name, "cfg": spec.cfg.model_dump(mode="json"),
                   "controller": spec.controller, "grid": spec.grid,
                   "reference": spec.reference}
        spec_path.write_bytes(pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL))
        cmd = [sys.executable, "-m", "resilient_hems.studies.bench", str(spec_path),
               str(out_path)]
        # the child imports the same package as this process, whatever is installed
        src = str(Path(__file__).resolve().parents[2])
        env = {**os.environ,
               "PYTHONPATH": os.pathsep.join(filter(None, [src, os.environ.get("PYTHONPATH")]))}
        other: list[str] = []
        with subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True, env=env) as proc:
            assert proc.stderr is not None
            for line in proc.stderr:
                if line.startswith(_PROGRESS):
                    k, n = (int(x) for x in line[len(_PROGRESS):].split())
                    if progress is not None:
                        progress(k, n)
                else:
                    other.append(line)
            rc = proc.wait()
        if rc != 0 or not out_path.exists():
            tail = "".join(other[-30:])
            raise RuntimeError(f"bench case {spec.name} failed (exit code {rc}):\n{tail}")
        return pickle.loads(out_path.read_bytes())


def _solver_label(spec: CaseSpec) -> str:
    if spec.controller != "mpc":
        return "rules"
    if spec.grid is not None:
        label = grid_label(spec.grid)
        if spec.reference is not None:
            r = spec.reference
            label += f" + HiGHS {r.mip_rel_gap:g}/{r.time_limit_s:g}s"
        return label
    solver = spec.cfg.controller.solver
    return grid_label(_SHIPPED) if solver == "dp" else solver


def grid_label(g: DPGrid) -> str:
    """E.g. 'dp 0.1C x 2.5Wh in +-250Wh of 0.2C x 40Wh'."""
    label = f"dp {g.t_step_c:g}C x {g.e_step_wh:g}Wh"
    if g.guide is not None:
        label += f" in +-{g.tube_half_width_wh:g}Wh of {g.guide[0]:g}C x {g.guide[1]:g}Wh"
    return label


def _pct(x: np.ndarray, q: float) -> float | None:
    return float(np.percentile(x, q)) if x.size else None


def case_summary(spec: CaseSpec, run: dict[str, Any]) -> dict[str, Any]:
    """Timings, gaps, counts and closed-loop metrics of one case."""
    cfg, ts = spec.cfg, run["ts"]
    m = run_metrics(ts, cfg.simulation.step_s, cfg.fridge.t_low_c, cfg.fridge.t_high_c)
    src = ts["source"].astype(str)
    solved = (~src.isin(["baseline", "safe_default"])).to_numpy()
    times = ts.loc[solved, "solve_time_s"].to_numpy(dtype=float)
    gaps = ts.loc[(src == "mpc").to_numpy(), "solve_gap"].to_numpy(dtype=float)
    solver = _solver_label(spec)
    proven = spec.controller == "mpc" and (
        spec.reference is not None if spec.grid is not None else cfg.controller.solver != "dp")
    return {
        "name": spec.name,
        "days": cfg.simulation.days,
        "steps": len(ts),
        "controller": spec.controller,
        "weights": cfg.controller.weights if spec.controller == "mpc" else None,
        "solver": solver,
        "inputs_s": run["inputs_s"],
        "build_s": run["build_s"],
        "loop_s": run["loop_s"],
        "closed_loop_s": run["build_s"] + run["loop_s"],
        "n_solves": int(times.size),
        "solve_time_median_s": _pct(times, 50),
        "solve_time_p95_s": _pct(times, 95),
        "solve_time_p99_s": _pct(times, 99),
        "solve_time_max_s": float(times.max()) if times.size else None,
        # the solver's own gap at exit; a DP reports none (see max_gap / gap_basis)
        "solver_gap_median": float(np.median(gaps)) if gaps.size and proven else None,
        "solver_gap_max": float(gaps.max()) if gaps.size and proven else None,
        "median_gap": float(np.median(gaps)) if gaps.size and proven else None,
        "max_gap": float(gaps.max()) if gaps.size and proven else None,
        "gap_basis": "solver (proven)" if proven else (
            "not proven by the solver" if spec.controller == "mpc" else "n/a"),
        "n_time_limit": m["time_limit_steps"],
        # every step not commanded by a fresh plan: the baseline rule or an older plan
        "n_fallbacks": sum(int(m.get(k, 0)) for k in ("fallback_steps", "previous_plan_steps",
                                                         "safe_default_steps")),
        "fridge_violation_h_per_day": m["fridge_violation_h_per_day"],
        "fridge_violation_samples": m["fridge_violation_samples"],
        "secondary_not_served_pct": m["secondary_not_served_pct"],
        "fridge_not_served_h_per_day": m["fridge_not_served_h_per_day"],
        "peak_rss_mb": run["peak_rss_mb"],
        "isolated_process": bool(run.get("isolated", False)),
    }


# ---- sampled horizons ------------------------------------------------------------------


def horizon_at(exo: Exogenous, ts: pd.DataFrame, k: int, n: int) -> HorizonInputs:
    """The inputs of step k of a recorded closed loop (its measured state, perfect forecast)."""
    return HorizonInputs(
        t_fr0_c=float(ts["t_fr_c"].iloc[k]),
        e_bat0_wh=float(ts["e_bat_wh"].iloc[k]),
        pv_wh=exo.pv_wh[k:k + n],
        t_house_c=exo.t_house_c[k:k + n],
        secondary_wh=exo.secondary_wh[k:k + n],
    )


def _plan_record(model: ControllerModel, inp: HorizonInputs, plan: Plan,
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


def _timed(fn: Callable[[], Plan]) -> tuple[Plan, float]:
    t0 = time.perf_counter()
    plan = fn()
    return plan, time.perf_counter() - t0


def reference_solve(model: ControllerModel, inp: HorizonInputs, start: Plan | None,
                    opts: BenchOptions) -> SolveRecord:
    """HiGHS to ``ref_gap`` in ``ref_limit_s`` from the given plan (fresh model each time)."""
    with _quiet_stdout():
        milp = MILPSolver(model, MILPOptions(mip_rel_gap=opts.ref_gap,
                                             time_limit_s=opts.ref_limit_s,
                                             threads=opts.threads))
    plan, elapsed = _timed(lambda: milp.solve(inp, start=start))
    rec = _plan_record(model, inp, plan, elapsed)
    rec.build_s = milp.build_time_s
    return rec


def _best_bound(*recs: SolveRecord | None) -> float | None:
    bounds = [r.bound for r in recs if r is not None and r.bound is not None
              and math.isfinite(r.bound)]
    return max(bounds) if bounds else None


def _best_objective(*recs: SolveRecord) -> float | None:
    js = [r.objective for r in recs if r.feasible and math.isfinite(r.objective)]
    return min(js) if js else None


def _better_start(*plans: Plan) -> Plan | None:
    """The optimal-status plan with the lowest J (a MIP start), if any."""
    ok = [p for p in plans if p.status == "optimal" and np.all(np.isfinite(p.u_fr))]
    return min(ok, key=lambda p: p.objective) if ok else None


def _gap_vs(obj: float, bound: float | None) -> float | None:
    if bound is None or not math.isfinite(obj):
        return None
    return (obj - bound) / max(abs(bound), 1e-9)


def _stats(recs: list[SolveRecord], ref_obj: list[float]) -> dict[str, Any]:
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
        "time_median_s": _pct(t, 50),
        "time_p95_s": _pct(t, 95),
        "time_max_s": float(t.max()) if t.size else None,
        "build_median_s": _pct(b, 50),
        "solver_gap_median": _pct(gaps, 50),
        "solver_gap_max": float(gaps.max()) if gaps.size else None,
        "n_time_limit": sum(r.status.startswith("time_limit") for r in recs),
        "n_no_solution": sum(not math.isfinite(r.objective) for r in recs),
        "gap_vs_bound_median": _pct(gvb, 50),
        "gap_vs_bound_max": float(gvb.max()) if gvb.size else None,
        "n_proven_within_guarantee": int((gvb <= GUARANTEE_REL_GAP).sum()),
        "gap_vs_best_median": _pct(gbest, 50),
        "gap_vs_best_max": float(gbest.max()) if gbest.size else None,
        "n_worse_than_shipped": worse,
    }


def solve_sample(model: ControllerModel, inp: HorizonInputs, shipped: Any, opts: BenchOptions,
                 methods: Sequence[str] = ()) -> dict[str, SolveRecord]:
    """One horizon solved by the shipped solver, the DP on FINE_GRID, HiGHS to ``ref_gap``
    from the better of those two plans, and the given PuLP methods; each record carries its
    gap to the best HiGHS dual bound and to the best J any of them found."""
    # sampled horizons do not follow each other: no warm start from the previous sample
    solve = getattr(shipped.solve, "cold", shipped.solve)
    plan, elapsed = _timed(lambda: solve(inp))
    a = _plan_record(model, inp, plan, elapsed)
    fine_plan, fine_t = _timed(lambda: solve_dp(model, inp, FINE_GRID))
    fine = _plan_record(model, inp, fine_plan, fine_t)
    ref = reference_solve(model, inp, _better_start(plan, fine_plan), opts)
    rows = {"shipped": a, "dp_fine": fine, "reference": ref}
    if "pulp_highs" in methods:
        rows["pulp_highs"] = solve_pulp(model, inp, "highs", opts.limit_s, opts.mip_rel_gap,
                                        opts.threads)
    if "pulp_cbc" in methods:
        rows["pulp_cbc"] = solve_pulp(model, inp, "cbc", opts.limit_s, opts.mip_rel_gap,
                                      opts.threads)
    bound = _best_bound(ref, rows.get("pulp_highs"))
    best = _best_objective(*rows.values())
    for r in rows.values():
        r.gap_vs_bound = _gap_vs(r.objective, bound)
        r.gap_vs_best = _gap_vs(r.objective, best)
    return rows


def _sample_entry(k: int, inp: HorizonInputs, rows: dict[str, SolveRecord]) -> dict[str, Any]:
    return {"step": k, "t_fr0_c": inp.t_fr0_c, "e_bat0_wh": inp.e_bat0_wh,
            "best_bound": _best_bound(*rows.values()),
            "best_objective": _best_objective(*rows.values()),
            **{key: asdict(r) for key, r in rows.items()}}


def compare_on_sample(
    name: str, spec: CaseSpec, run: dict[str, Any], exo: Exogenous, opts: BenchOptions,
    methods: Sequence[str], progress: Progress | None = None,
) -> dict[str, Any]:
    """(a) shipped vs (b) PuLP + HiGHS vs (c) PuLP + CBC on every ``sample_every``-th
    horizon of a recorded closed loop, each scored against the best HiGHS dual bound and
    the best J found."""
    cfg, ts = spec.cfg, run["ts"]
    model = controller_model(cfg)
    shipped = mpc_of(make_controller(cfg, "mpc"))
    steps = list(range(0, len(ts), opts.sample_every))
    samples = []
    recs: dict[str, list[SolveRecord]] = {
        m: [] for m in ("shipped", "dp_fine", "reference", *methods)}
    for i, k in enumerate(steps):
        inp = horizon_at(exo, ts, k, model.n)
        rows = solve_sample(model, inp, shipped, opts, methods)
        for key, r in rows.items():
            recs[key].append(r)
        samples.append(_sample_entry(k, inp, rows))
        if progress is not None:
            progress(i + 1, len(steps))
    shipped_obj = [r.objective for r in recs["shipped"]]
    stats = {key: _stats(v, shipped_obj) for key, v in recs.items()}
    a_med = stats["shipped"]["time_median_s"]
    ratios = {
        m: (stats[m]["time_median_s"] / a_med) if a_med else None for m in methods
    }
    return {
        "case": name,
        "solver_shipped": _solver_label(spec),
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
    solver = mpc_of(make_controller(cfg1, "mpc"))
    ts = shipped["ts"]
    steps = list(range(0, len(ts), opts.quality_every))
    samples, shipped_recs = [], []
    for i, k in enumerate(steps):
        inp = horizon_at(exo, ts, k, model.n)
        rows = solve_sample(model, inp, solver, opts)
        shipped_recs.append(rows["shipped"])
        samples.append(_sample_entry(k, inp, rows))
        if progress is not None:
            progress(i + 1, len(steps))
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
            "median": _pct(g, 50),
            "p95": _pct(g, 95),
            "max": float(g.max()) if g.size else None,
            "vs_bound_median": _pct(gb, 50),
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


# ---- the whole benchmark ---------------------------------------------------------------


def _measured_gap(comp: dict[str, Any] | None) -> dict[str, Any]:
    if comp is None:
        return {}
    s = comp["stats"]["shipped"]
    return {"max_gap": s["gap_vs_best_max"], "median_gap": s["gap_vs_best_median"],
            "max_gap_vs_bound": s["gap_vs_bound_max"],
            "n_proven_within_guarantee": s["n_proven_within_guarantee"],
            "gap_basis": f"(J - best J found)/abs(best J), {s['n']} sampled solves"}


def run_bench(
    opts: BenchOptions = BenchOptions(),
    cfg: ScenarioConfig | None = None,
    progress: ProgressFactory | None = None,
) -> dict[str, Any]:
    """Run the benchmark; returns everything (JSON-ready; write it with ``write_json``)."""
    t_start = time.perf_counter()
    env = environment()  # the commit this run starts from
    base = ScenarioConfig() if cfg is None else cfg
    main_cfg = base.updated(simulation={"days": float(opts.days)})
    methods = [m for m in ("pulp_highs", "pulp_cbc") if m in opts.cases]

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
    for name, over in MPC_CASES.items():
        if name in opts.cases:
            specs.append(CaseSpec(name, main_cfg.updated(controller=over) if over else main_cfg,
                                  "mpc"))
    if "baseline" in opts.cases:
        specs.append(CaseSpec("baseline", main_cfg, "baseline"))
    runs = {spec.name: (spec, run(spec)) for spec in specs}

    exo = build_exogenous(main_cfg) if any(n in MPC_CASES for n in runs) else None
    comparisons: dict[str, Any] = {}
    for name, (spec, res) in runs.items():
        if name not in COMPARED or exo is None:
            continue
        n_samples = len(range(0, len(res["ts"]), opts.sample_every))
        comparisons[name] = compare_on_sample(name, spec, res, exo, opts, methods,
                                              bar(f"sample {name}", n_samples))

    quality = None
    quality_cases = []
    if "quality" in opts.cases:
        cfg1 = base.updated(simulation={"days": 1.0})
        ship_spec = CaseSpec("mpc_1day", cfg1, "mpc")
        if opts.days == 1 and "mpc" in runs:
            ship = runs["mpc"][1]
        else:
            ship = run(ship_spec)
            quality_cases.append(ship["summary"])
        settings = ReferenceSettings(opts.ref_gap, opts.ref_loop_limit_s, opts.threads)
        ref_spec = CaseSpec("mpc_1day_reference", cfg1, "mpc", grid=FINE_GRID,
                            reference=settings if opts.reference == "milp" else None)
        ref = run(ref_spec)
        quality_cases.append(ref["summary"])
        exo1 = build_exogenous(cfg1)
        n_q = len(range(0, cfg1.simulation.n_steps, opts.quality_every))
        quality = quality_check(cfg1, ship, ref, exo1, opts, bar("quality bounds", n_q))
        quality["reference_method"] = _solver_label(ref_spec)

    cases = []
    for name, (_, res) in runs.items():
        summary = dict(res["summary"])
        if summary["gap_basis"] == "not proven by the solver":
            summary.update(_measured_gap(comparisons.get(name)))
        cases.append(summary)
    cases += quality_cases
    result = {
        "benchmark": "hems bench",
        "options": asdict(opts),
        "scenario": {"weather": "Irma week (bundled)" if not base.weather.path else
                     base.weather.path, "start": base.simulation.start.isoformat(),
                     "days": opts.days, "horizon_steps": base.controller.horizon_steps,
                     "step_s": base.simulation.step_s},
        **env,
        "commit_at_end": environment()["commit"],
        "cases": cases,
        "comparisons": list(comparisons.values()),
        "quality": quality,
    }
    result["targets"] = evaluate_targets(result)
    result["bench_process_peak_rss_mb"] = peak_rss_mb()
    result["bench_wall_s"] = time.perf_counter() - t_start
    return _clean(result)


def evaluate_targets(result: dict[str, Any]) -> list[dict[str, Any]]:
    """The issue's targets for the default MPC: value, target, pass (None if not run)."""
    out: list[dict[str, Any]] = []

    def add(name: str, value: Any, target: str, ok: bool | None) -> None:
        out.append({"name": name, "value": value, "target": target, "pass": ok})

    mpc = next((c for c in result["cases"] if c["name"] == "mpc"), None)
    comp = next((c for c in result["comparisons"] if c["case"] == "mpc"), None)
    if mpc is not None:
        add("fallbacks", mpc["n_fallbacks"], "0", mpc["n_fallbacks"] == 0)
        add("time-limit solves (reported)", mpc["n_time_limit"], "reported", True)
        mg = mpc.get("max_gap")
        add("optimality guarantee: max gap (see gap_basis)", mg, f"<= {GUARANTEE_REL_GAP:g}",
            None if mg is None else bool(mg <= GUARANTEE_REL_GAP))
        if comp is not None:
            s = comp["stats"]["shipped"]
            add("sampled solves proven within it by a HiGHS bound",
                f"{s['n_proven_within_guarantee']}/{s['n']}", "reported", True)
        for key, label in (("solve_time_p95_s", "per-solve p95 (s)"),
                           ("solve_time_max_s", "per-solve max (s)"),
                           ("closed_loop_s", f"closed loop incl. build (s), {mpc['days']:g} d"),
                           ("peak_rss_mb", "peak RSS of a case process (MB)")):
            v = mpc[key]
            add(label, v, f"<= {TARGETS[key]:g}", None if v is None else bool(v <= TARGETS[key]))
    if comp is not None:
        for m in ("pulp_highs", "pulp_cbc"):
            r = comp["ratio_median_time"].get(m)
            t = TARGETS[f"ratio_{m}"]
            add(f"ratio median time {m} / shipped", r, f">= {t:g}",
                None if r is None else bool(r >= t))
    q = result.get("quality")
    if q is not None:
        for k, v in q["checks"].items():
            add(f"quality (1 day): {k}", v, "true", bool(v))
    return out


# ---- tables ----------------------------------------------------------------------------


def _ms(x: float | None) -> str:
    if x is None:
        return ""
    return f"{1e3 * x:.0f}" if x >= 0.1 else f"{1e3 * x:.1f}"


def _slash(*xs: str) -> str:
    return "" if all(not x for x in xs) else "/".join(xs)


def _num(x: Any, fmt: str) -> str:
    if x is None:
        return ""
    if isinstance(x, bool):
        return "yes" if x else "no"
    return format(x, fmt)


CASE_COLUMNS = ("case", "days", "solver", "build s", "solve ms p50/p95/p99/max", "max gap",
                "TL/FB", "loop s", "viol. h/day", "sec. n.s. %", "RSS MB")
"""TL/FB: solves that hit the time limit / steps not commanded by a fresh plan; viol.: fridge
outside the band; sec. n.s.: secondary load not served; RSS: peak of the case's process."""
COMPARE_COLUMNS = ("case", "method", "n", "ms p50/p95/max", "build ms", "solver gap p50/max",
                   "TL", "J gap vs bound p50/max", "J gap vs best p50/max",
                   "time ratio p50 vs (a)")


def _gap(x: float | None) -> str:
    if x is None:
        return ""
    p = 100.0 * x
    if p >= 10:
        return f"{p:.0f}%"
    return f"{p:.2g}%" if p >= 0.01 else "<0.01%"


def case_rows(result: dict[str, Any]) -> list[list[str]]:
    rows = []
    for c in result["cases"]:
        times = _slash(*(_ms(c[k]) for k in ("solve_time_median_s", "solve_time_p95_s",
                                              "solve_time_p99_s", "solve_time_max_s")))
        rows.append([
            c["name"], f"{c['days']:g}", c["solver"], f"{c['build_s']:.3f}", times,
            _gap(c.get("max_gap")), f"{c['n_time_limit']}/{c['n_fallbacks']}",
            f"{c['closed_loop_s']:.1f}", f"{c['fridge_violation_h_per_day']:.4f}",
            f"{c['secondary_not_served_pct']:.2f}", f"{c['peak_rss_mb']:.0f}",
        ])
    return rows


METHOD_LABELS = {"shipped": "(a) shipped", "dp_fine": "DP, grid 4x finer",
                 "reference": "HiGHS reference",
                 "pulp_highs": "(b) PuLP + HiGHS", "pulp_cbc": "(c) PuLP + CBC"}


def compare_rows(result: dict[str, Any]) -> list[list[str]]:
    rows = []
    for comp in result["comparisons"]:
        for key, s in comp["stats"].items():
            ratio = comp["ratio_median_time"].get(key)
            label = METHOD_LABELS[key]
            if key == "shipped":
                label += f" ({comp['solver_shipped']})"
            rows.append([
                comp["case"], label, str(s["n"]),
                _slash(*(_ms(s[k]) for k in ("time_median_s", "time_p95_s", "time_max_s"))),
                _ms(s["build_median_s"]),
                _slash(_gap(s["solver_gap_median"]), _gap(s["solver_gap_max"])),
                str(s["n_time_limit"]),
                _slash(_gap(s["gap_vs_bound_median"]), _gap(s["gap_vs_bound_max"])),
                _slash(_gap(s["gap_vs_best_median"]), _gap(s["gap_vs_best_max"])),
                "" if ratio is None else f"{ratio:.0f}x",
            ])
    return rows


def target_rows(result: dict[str, Any]) -> list[list[str]]:
    def show(v: Any) -> str:
        if isinstance(v, bool):
            return str(v).lower()
        if isinstance(v, float):
            return f"{v:.4g}"
        return "" if v is None else str(v)

    return [[t["name"], show(t["value"]), t["target"],
             {True: "PASS", False: "FAIL", None: "not run"}[t["pass"]]]
            for t in result["targets"]]


TARGET_COLUMNS = ("target", "value", "required", "")
QUALITY_COLUMNS = ("check (1 day)", "shipped", "reference", "difference", "tolerance", "")


def quality_rows(result: dict[str, Any]) -> list[list[str]]:
    q = result.get("quality")
    if not q:
        return []
    cl, ok = q["closed_loop"], q["checks"]
    og = q["objective_gap"]
    mark = {True: "PASS", False: "FAIL"}
    return [
        ["fridge violation h/day", f"{cl['shipped']['fridge_violation_h_per_day']:.4f}",
         f"{cl['reference']['fridge_violation_h_per_day']:.4f}",
         f"{cl['fridge_violation_diff_h_per_day']:.4f}",
         f"{cl['fridge_violation_tol_h_per_day']:.4f} (1 step)",
         mark[ok["fridge_violation_match"]]],
        ["secondary not served %", f"{cl['shipped']['secondary_not_served_pct']:.2f}",
         f"{cl['reference']['secondary_not_served_pct']:.2f}",
         f"{cl['secondary_not_served_diff_pct']:.2f} "
         f"({cl['secondary_not_served_diff_steps']} steps)",
         f"{cl['secondary_not_served_tol_pct']:.2f}", mark[ok["secondary_not_served_match"]]],
        [f"J gap vs best J found, {og['n_samples']} solves p50/p95/max",
         _slash(_gap(og["median"]), _gap(og["p95"]), _gap(og["max"])), "", "",
         f"<= {_gap(q['guarantee_rel_gap'])}", mark[ok["objective_within_guarantee"]]],
        ["J gap vs HiGHS bound p50/max (proven within the guarantee)",
         _slash(_gap(og["vs_bound_median"]), _gap(og["vs_bound_max"])), "", "",
         f"{og['n_proven_within_guarantee']}/{og['n_samples']}", "reported"],
    ]


def tables(result: dict[str, Any]) -> list[tuple[str, tuple[str, ...], list[list[str]]]]:
    """(title, columns, rows) of every table, for the CLI (rich) and for markdown."""
    out = [("Closed-loop cases", CASE_COLUMNS, case_rows(result))]
    if result["comparisons"]:
        first = result["comparisons"][0]
        out.append((f"Same horizons (every {first['sample_every']} steps of the shipped loop): "
                    f"(a) vs (b) vs (c), limit {first['limit_s']:g} s, gap "
                    f"{first['mip_rel_gap']:g}",
                    COMPARE_COLUMNS, compare_rows(result)))
    if result.get("quality"):
        out.append((f"Quality check against {result['quality']['reference_method']}",
                     QUALITY_COLUMNS, quality_rows(result)))
    out.append(("Targets (default MPC)", TARGET_COLUMNS, target_rows(result)))
    return out


def markdown(result: dict[str, Any]) -> str:
    """All tables as markdown."""
    parts = []
    for title, cols, rows in tables(result):
        parts.append(f"**{title}**\n")
        parts.append("| " + " | ".join(cols) + " |")
        parts.append("|" + "---|" * len(cols))
        parts += ["| " + " | ".join(r) + " |" for r in rows]
        parts.append("")
    return "\n".join(parts)


def _clean(obj: Any) -> Any:
    """NaN and infinities as None (strict JSON), numpy scalars as Python numbers."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


if __name__ == "__main__":
    sys.exit(_worker_main(sys.argv[1:]))
