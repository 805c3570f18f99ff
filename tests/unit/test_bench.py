"""Tests of the benchmark study: the PuLP model is the same MILP as ours, and a quick run
produces every field the JSON promises (no timing assertions: CI machines vary)."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.mpc.milp import MILPOptions, MILPSolver
from resilient_hems.control.mpc.problem import HorizonInputs, controller_model
from resilient_hems.exogenous import build_exogenous
from resilient_hems.results import write_json
from resilient_hems.studies.bench import (
    CASES,
    BenchOptions,
    build_pulp_milp,
    parse_cases,
    quick_options,
    replay,
    run_bench,
    solve_pulp,
)

pytest.importorskip("pulp")

CFG = ScenarioConfig().updated(simulation={"days": 1.0})
EXO = build_exogenous(CFG)


def _horizon(n: int, k: int, t0: float, e0: float) -> HorizonInputs:
    return HorizonInputs(
        t_fr0_c=t0,
        e_bat0_wh=e0,
        pv_wh=EXO.pv_wh[k:k + n],
        t_house_c=EXO.t_house_c[k:k + n],
        secondary_wh=EXO.secondary_wh[k:k + n],
    )


# (weights, N, start step, T0, E0): night and day steps, warm and cold fridge, battery
# near empty (the e_lo limit binds), half full, and full (charges clipped at e_hi)
CASES_SMALL = [
    ("priority", 6, 0, 2.0, 5400.0),
    ("priority", 12, 60, 4.5, 1150.0),
    ("priority", 12, 100, 3.0, 3000.0),
    ("priority", 9, 126, 1.0, 1300.0),
    ("paper", 6, 0, 2.0, 5400.0),
    ("paper", 12, 60, 4.5, 1150.0),
    ("paper", 12, 80, 0.5, 5300.0),
    ("paper", 10, 126, 3.9, 2000.0),
]


@pytest.mark.parametrize(("weights", "n", "k", "t0", "e0"), CASES_SMALL)
def test_pulp_model_matches_our_milp(weights: str, n: int, k: int, t0: float,
                                     e0: float) -> None:
    model = dataclasses.replace(
        controller_model(CFG.updated(controller={"weights": weights})), n=n
    )
    inp = _horizon(n, k, t0, e0)
    ours = MILPSolver(model, MILPOptions(mip_rel_gap=0.0, time_limit_s=60.0)).solve(inp)
    highs = solve_pulp(model, inp, "highs", time_limit_s=60.0, mip_rel_gap=0.0)
    cbc = solve_pulp(model, inp, "cbc", time_limit_s=60.0, mip_rel_gap=0.0)
    assert ours.status == highs.status == cbc.status == "optimal"
    ref = ours.info["highs_objective"]
    scale = max(abs(ref), 1.0)
    # the solvers' own optimal objectives agree ...
    assert highs.solver_objective == pytest.approx(ref, rel=1e-6, abs=1e-6 * scale)
    assert cbc.solver_objective == pytest.approx(ref, rel=1e-6, abs=1e-6 * scale)
    # ... and so do the objectives of their decisions replayed through the model
    j_ours, ok = replay(model, inp, ours.u_fr, ours.u_s, ours.gamma)
    assert ok and highs.feasible and cbc.feasible
    assert highs.objective == pytest.approx(j_ours, rel=1e-6, abs=1e-6 * scale)
    assert cbc.objective == pytest.approx(j_ours, rel=1e-6, abs=1e-6 * scale)


def test_pulp_model_has_the_same_size_as_ours() -> None:
    model = dataclasses.replace(controller_model(CFG), n=12)
    pm = build_pulp_milp(model, _horizon(12, 0, 2.0, 5400.0))
    milp = MILPSolver(model)
    lp = milp.highs.getLp()
    assert len(pm.problem.variables()) == lp.num_col_
    assert pm.problem.numConstraints() == lp.num_row_
    n_int = sum(v.cat == "Integer" for v in pm.problem.variables())
    assert n_int == 2 * 12


def test_parse_cases_and_options_reject_unknown_names() -> None:
    assert parse_cases(None) == CASES
    assert parse_cases("mpc, baseline") == ("mpc", "baseline")
    assert parse_cases("mpc_hybrid") == ("mpc_hybrid",)  # extra case, only when named
    assert "mpc_hybrid" not in CASES and "mpc_numpy" not in CASES
    with pytest.raises(ValueError, match="unknown bench case"):
        parse_cases("mpc,nonsense")
    with pytest.raises(ValueError, match="unknown bench case"):
        BenchOptions(cases=("fast",))
    with pytest.raises(ValueError, match="sample_every"):
        BenchOptions(sample_every=0)


def _no_nan(text: str) -> None:
    def reject(name: str) -> None:
        raise AssertionError(f"non-finite {name} in JSON")

    json.loads(text, parse_constant=reject)


def test_quick_run_writes_every_promised_field(tmp_path: Path) -> None:
    partial: list[dict] = []
    result = run_bench(quick_options(), checkpoint=partial.append)
    # results so far after every stage: each holds the one before it, none is complete
    assert len(partial) >= 7 and not any(p["complete"] for p in partial)
    assert len(partial[0]["cases"]) == 1 and result["complete"] is True
    for before, after in itertools.pairwise(partial):
        assert [c["name"] for c in after["cases"][:len(before["cases"])]] == [
            c["name"] for c in before["cases"]]
        assert len(after["comparisons"]) >= len(before["comparisons"])
    assert partial[-1]["cases"] == result["cases"]
    path = tmp_path / "bench.json"
    write_json(path, result)
    text = path.read_text()
    _no_nan(text)
    data = json.loads(text)
    for key in ("commit", "machine", "versions", "cases", "comparisons", "quality",
                "every_solve", "targets", "options", "kernels"):
        assert key in data
    assert data["machine"]["cpu_count"] >= 1
    for dist in ("highspy", "pulp"):
        assert data["versions"][dist]
    names = {c["name"] for c in data["cases"]}
    assert {"mpc", "mpc_paper", "mpc_size_f", "mpc_1mwh", "baseline",
            "mpc_1day_reference"} <= names
    assert set(data["kernels"]["entry_points"]) == {"reachable_rows", "backward_2d",
                                                   "forward_2d", "backward_1d", "forward_1d",
                                                   "rollout"}
    required = ("name", "solve_time_median_s", "solve_time_p95_s", "solve_time_max_s",
                "closed_loop_s", "max_gap", "n_time_limit", "n_fallbacks")
    for case in data["cases"]:
        for key in required:
            assert key in case, (case["name"], key)
        assert case["peak_rss_mb"] > 0
        assert case["closed_loop_s"] >= 0
        if case["controller"] == "mpc":
            assert case["solve_time_median_s"] > 0
            assert case["n_solves"] == case["steps"] == 144
    mpc = next(c for c in data["cases"] if c["name"] == "mpc")
    assert mpc["max_gap"] is not None  # measured against the best J found on the sample
    comps = {c["case"]: c for c in data["comparisons"]}
    assert set(comps) == {"mpc", "mpc_paper", "mpc_size_f"}
    big = next(c for c in data["cases"] if c["name"] == "mpc_1mwh")
    assert big["dp_grid"]["coarsened"] and big["dp_grid"]["full_range_cells"] == 432
    assert not mpc["dp_grid"]["coarsened"]
    for comp in comps.values():
        assert set(comp["stats"]) == {"shipped", "dp_fine", "reference", "pulp_highs",
                                      "pulp_cbc", "dp_numpy", "highs_lp"}
        for method in ("pulp_highs", "pulp_cbc", "dp_numpy", "highs_lp"):
            assert comp["ratio_median_time"][method] > 0
        for s in comp["samples"]:
            assert s["best_bound"] is not None
            # every solver's replayed objective respects the best dual bound
            for key in ("shipped", "dp_fine", "reference", "pulp_highs", "pulp_cbc",
                        "dp_numpy"):
                j = s[key]["objective"]
                if j is not None:
                    assert j >= s["best_bound"] - 1e-6 * abs(s["best_bound"]), key
                    assert j >= s["best_objective"], key  # the best J is the least J
            # the numpy passes make the same plan; the LP relaxation bounds every plan
            assert s["dp_numpy"]["objective"] == s["shipped"]["objective"]
            assert s["highs_lp"]["objective"] is None
            assert s["highs_lp"]["bound"] <= s["best_objective"] + 1e-6 * abs(
                s["best_objective"])
    q = data["quality"]
    assert set(q["checks"]) == {"fridge_violation_match", "secondary_not_served_match",
                                "objective_within_guarantee"}
    assert all(isinstance(v, bool) for v in q["checks"].values())
    assert q["objective_gap"]["n_samples"] == len(q["samples"]) >= 1
    every = data["every_solve"]
    assert every["check_every"] == 24 and every["n_solves"] == 144
    # every compared case is checked on its own inputs: with size A's PV under size F's
    # battery the loop's J "beat" the 4x finer DP on all 6 steps (median gap -0.22 %)
    assert set(data["every_solve_by_case"]) == {"mpc", "mpc_paper", "mpc_size_f"}
    assert data["every_solve_by_case"]["mpc"] == every
    for case in data["every_solve_by_case"].values():
        assert case["n_compared"] == 6 and case["gap_median"] > -1e-4
        assert case["n_better_than_fine"] <= 3
    assert every["n_checked"] == every["n_compared"] == 6  # steps 0, 24, ..., 120
    assert every["gap_median"] <= every["gap_p95"] <= every["gap_max"]
    gaps = [w["gap_vs_fine"] for w in every["worst"]]
    assert gaps == sorted(gaps, reverse=True) and gaps[0] == every["gap_max"]
    for w in every["worst"]:
        assert w["step"] % 24 == 0
        assert w["gap_vs_fine"] == pytest.approx(
            (w["objective"] - w["fine_objective"]) / abs(w["fine_objective"]), rel=1e-9)
    assert every["n_above_guarantee"] == len(every["above_guarantee"])
    assert all(w["gap_vs_fine"] > 0.01 for w in every["above_guarantee"])
    assert all(t["pass"] in (True, False, None) for t in data["targets"])
    assert not math.isnan(data["bench_wall_s"])
    assert np.isfinite(data["bench_process_peak_rss_mb"])


def test_every_solve_summary_certifies_against_the_bound() -> None:
    """Hand-made checks: a solve is certified when (J - bound) / |bound| <= 1 %, and every
    other one (no bound, or a bound too far) is listed, worst first."""
    from resilient_hems.studies.bench.sampling import _Check, _every_solve_summary

    opts = BenchOptions(certify_limit_s=5.0)
    shipped = {0: -1000.0, 1: -1000.0, 2: -990.0, 3: -500.0}
    checks = {
        0: _Check(-1000.0, 0.1, bound=-1005.0, highs_status="optimal", highs_time_s=1.0,
                  highs_objective=-1000.0),
        1: _Check(-1002.0, 0.1, bound=-1020.0, highs_status="time_limit", highs_time_s=5.0,
                  highs_objective=-1002.0),
        2: _Check(-1000.0, 0.1, bound=-1001.0, highs_status="optimal", highs_time_s=2.0,
                  highs_objective=-1000.0),
        3: _Check(-500.0, 0.1, bound=None, highs_status="error", highs_time_s=0.1),
    }
    out = _every_solve_summary("mpc", opts, 4, [0, 1, 2, 3], shipped, checks)
    # gaps vs the finer DP: 0, 2/1002, 10/1000, 0 ; vs the bound: 5/1005, 20/1020, 11/1001
    assert out["gap_max"] == pytest.approx(0.01)
    assert out["n_above_guarantee"] == 0  # 1 % exactly is within it
    assert out["n_certified"] == 1  # only step 0: 0.50 %
    assert [r["step"] for r in out["not_certified"]] == [3, 1, 2]  # no bound counts as worst
    assert out["certified_gap_max"] == pytest.approx(20.0 / 1020.0)
    assert out["highs_time_median_s"] == pytest.approx(1.5)
    # HiGHS found better plans than the shipped J on steps 1 and 2 (2 and 10 units)
    assert out["n_highs_better"] == 2
    assert out["gap_vs_highs_max"] == pytest.approx(0.01)


def test_a_case_process_peak_memory_is_its_own_not_its_parents() -> None:
    """ru_maxrss survives exec: a small child of a big parent read the parent's peak.
    Here the parent holds 400 MB when it starts a child that imports next to nothing."""
    import subprocess
    import sys

    ballast = np.ones(50_000_000)  # 400 MB, touched
    code = ("from resilient_hems.studies.bench.environment import peak_rss_mb; "
            "print(peak_rss_mb())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert float(out.stdout) < 200.0, out.stdout
    assert ballast.sum() == 50_000_000
