"""The closed-loop cases: build a controller (optionally with a DP grid or the reference
solve), run it, one case per fresh process so that each reports its own peak memory.

Run as ``python -m resilient_hems.studies.bench.cases SPEC OUT`` by
:func:`run_case_isolated`."""

from __future__ import annotations

import math
import os
import pickle
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.factory import SolveFactory, VariantRun, make_controller, variant
from resilient_hems.control.mpc.dp import DPGrid, solve_dp
from resilient_hems.control.mpc.dp.grid import full_windows
from resilient_hems.control.mpc.milp import MILPOptions, MILPSolver
from resilient_hems.control.mpc.problem import (
    ControllerModel,
    HorizonInputs,
    Plan,
    controller_model,
    simulate_model,
)
from resilient_hems.exogenous import Exogenous, build_exogenous
from resilient_hems.messages import SolveStatus
from resilient_hems.metrics import run_metrics
from resilient_hems.sim.loop import Progress, run_closed_loop
from resilient_hems.studies.bench.environment import peak_rss_mb, quiet_stdout
from resilient_hems.studies.bench.options import SHIPPED_GRID
from resilient_hems.studies.bench.records import percentile, replay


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
            with quiet_stdout():
                self.milp = MILPSolver(m, MILPOptions(mip_rel_gap=st.mip_rel_gap,
                                                      time_limit_s=st.time_limit_s,
                                                      threads=st.threads))
        hp = self.milp.solve(inp, start=dp_plan if dp_plan.status is SolveStatus.OPTIMAL else None)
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
            status=(SolveStatus.OPTIMAL if gap <= st.mip_rel_gap * (1 + 1e-9)
                    else SolveStatus.TIME_LIMIT),
            gap=max(gap, 0.0), solve_time_s=time.perf_counter() - t0,
            info={"dual_bound": bound, "from_milp": float(label == "milp"),
                  "dp_fine_objective": dp_plan.objective},
        )


@dataclass(frozen=True)
class CaseSpec:
    """One closed loop: a scenario as a controller variant runs it
    (``control.factory.resolve``), and (optionally) a DP grid override."""

    name: str
    run: VariantRun
    grid: DPGrid | None = None  # replaces the MPC's solve by solve_dp on this grid
    reference: ReferenceSettings | None = None  # with grid: the reference solve below

    @property
    def cfg(self) -> ScenarioConfig:
        return self.run.config

    @property
    def controller(self) -> str:
        return self.run.name


def run_case(spec: CaseSpec, progress: Progress | None = None,
             exo: Exogenous | None = None) -> dict[str, Any]:
    """Build inputs and controller, run the closed loop; timings, the series, peak RSS."""
    t0 = time.perf_counter()
    if exo is None:
        exo = build_exogenous(spec.cfg)
    inputs_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    controller = make_controller(spec.run, _solve_factory(spec))
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ts = run_closed_loop(spec.cfg, controller, exo, progress)
    loop_s = time.perf_counter() - t0
    return {"ts": ts, "inputs_s": inputs_s, "build_s": build_s, "loop_s": loop_s,
            "peak_rss_mb": peak_rss_mb()}


def _solve_factory(spec: CaseSpec) -> SolveFactory | None:
    """The case's replacement of the MPC's solver (its grid, or the reference solve)."""
    grid, reference = spec.grid, spec.reference
    if grid is None:
        return None
    if reference is not None:
        return lambda model: ReferenceSolve(model, grid, reference)
    return lambda model: partial(solve_dp, model, grid=grid)


_PROGRESS = "@@hems-bench-progress "


def _worker_main(argv: list[str]) -> int:
    """Entry point of a case process: ``python -m resilient_hems.studies.bench.cases SPEC OUT``
    (pickled CaseSpec in, pickled result out; progress lines on stderr)."""
    payload = pickle.loads(Path(argv[0]).read_bytes())
    # the scenario came resolved for its variant (run_case_isolated): not resolved again
    run = VariantRun(variant(payload.pop("controller")),
                     ScenarioConfig.model_validate(payload.pop("cfg")))
    spec = CaseSpec(**payload, run=run)
    every = max(spec.cfg.simulation.n_steps // 100, 1)

    def report(k: int, total: int) -> None:
        if k % every == 0 or k == total:
            print(f"{_PROGRESS}{k} {total}", file=sys.stderr, flush=True)

    result = run_case(spec, report)
    result["peak_rss_mb"] = peak_rss_mb()
    tmp = Path(argv[1] + ".tmp")
    tmp.write_bytes(pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))
    os.replace(tmp, argv[1])
    # the result is written: leave without the interpreter's teardown, in which a solver
    # thread still holding HiGHS has been seen to abort the process ("terminate called
    # without an active exception", exit -6) after a complete run
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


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
        cmd = [sys.executable, "-m", "resilient_hems.studies.bench.cases", str(spec_path),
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


def _is_mpc(spec: CaseSpec) -> bool:
    return spec.run.variant.kind == "mpc"


def solver_label(spec: CaseSpec) -> str:
    if not _is_mpc(spec):
        return "rules"
    if spec.grid is not None:
        label = grid_label(spec.grid)
        if spec.reference is not None:
            r = spec.reference
            label += f" + HiGHS {r.mip_rel_gap:g}/{r.time_limit_s:g}s"
        return label
    solver = spec.cfg.controller.solver
    if solver in ("dp", "dp_numpy"):
        return grid_label(replace(SHIPPED_GRID, kernel="numpy" if solver == "dp_numpy"
                                  else SHIPPED_GRID.kernel))
    return solver


def grid_label(g: DPGrid) -> str:
    """E.g. 'dp 0.1C x 1.25Wh in +-200Wh of 0.2C x 20Wh, refined 0.25Wh in +-300Wh'."""
    label = f"dp {g.t_step_c:g}C x {g.e_step_wh:g}Wh"
    if g.guide is not None:
        label += f" in +-{g.tube_half_width_wh:g}Wh of {g.guide[0]:g}C x {g.guide[1]:g}Wh"
    if g.refine is not None:
        label += f", refined {g.refine.e_step_wh:g}Wh in +-{g.refine.half_width_wh:g}Wh"
    if g.kernel == "numpy":
        label += " (numpy passes)"
    return label


def dp_grid_record(spec: CaseSpec) -> dict[str, Any] | None:
    """What grid the case's DP runs on for its battery: the full-range pass's E spacing
    (coarsened to at most ``max_e_cells`` cells for a large battery) and the tube's."""
    if not _is_mpc(spec) or (spec.grid is None and spec.cfg.controller.solver
                             not in ("dp", "dp_numpy")):
        return None
    g = SHIPPED_GRID if spec.grid is None else spec.grid
    model = controller_model(spec.cfg)
    asked = g.e_step_wh if g.guide is None else g.guide[1]
    full = full_windows(model, asked, g.max_e_cells)
    span = model.battery.e_hi_wh - model.battery.e_lo_wh
    return {"battery_span_wh": span, "full_range_e_step_asked_wh": asked,
            "full_range_e_step_wh": full.step_wh, "full_range_cells": full.cells,
            "coarsened": bool(full.step_wh > asked * (1 + 1e-9)),
            "tube_half_width_wh": g.tube_half_width_wh if g.guide is not None else None,
            "tube_e_step_wh": g.e_step_wh}


def case_summary(spec: CaseSpec, run: dict[str, Any]) -> dict[str, Any]:
    """Timings, gaps, counts and closed-loop metrics of one case."""
    cfg, ts = spec.cfg, run["ts"]
    m = run_metrics(ts, cfg.simulation.step_s, cfg.fridge.t_low_c, cfg.fridge.t_high_c,
                    food=cfg.food_safety.rules())
    src = ts["source"].astype(str)
    solved = (~src.isin(["baseline", "safe_default"])).to_numpy()
    times = ts.loc[solved, "solve_time_s"].to_numpy(dtype=float)
    gaps = ts.loc[(src == "mpc").to_numpy(), "solve_gap"].to_numpy(dtype=float)
    solver = solver_label(spec)
    proven = _is_mpc(spec) and (
        spec.reference is not None if spec.grid is not None else cfg.controller.solver != "dp")
    return {
        "name": spec.name,
        "days": cfg.simulation.days,
        "steps": len(ts),
        "controller": spec.run.variant.kind,
        "weights": cfg.controller.weights if _is_mpc(spec) else None,
        "solver": solver,
        "inputs_s": run["inputs_s"],
        "build_s": run["build_s"],
        "loop_s": run["loop_s"],
        "closed_loop_s": run["build_s"] + run["loop_s"],
        "n_solves": int(times.size),
        "solve_time_median_s": percentile(times, 50),
        "solve_time_p95_s": percentile(times, 95),
        "solve_time_p99_s": percentile(times, 99),
        "solve_time_max_s": float(times.max()) if times.size else None,
        # the solver's own gap at exit; a DP reports none (see max_gap / gap_basis)
        "solver_gap_median": float(np.median(gaps)) if gaps.size and proven else None,
        "solver_gap_max": float(gaps.max()) if gaps.size and proven else None,
        "median_gap": float(np.median(gaps)) if gaps.size and proven else None,
        "max_gap": float(gaps.max()) if gaps.size and proven else None,
        "gap_basis": "solver (proven)" if proven else (
            "not proven by the solver" if _is_mpc(spec) else "n/a"),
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
        "dp_grid": dp_grid_record(spec),
    }


if __name__ == "__main__":
    sys.exit(_worker_main(sys.argv[1:]))
