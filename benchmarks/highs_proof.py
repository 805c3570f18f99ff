"""How long HiGHS needs to prove the shipped DP's plan within 1 %, on the horizons a
``hems bench`` run sampled: each horizon is solved by the shipped DP (cold), then by our
in-place MILP on HiGHS with the DP's plan as MIP start, mip_rel_gap 1 %, one thread.

    python benchmarks/highs_proof.py bench.json [--case mpc] [--limit-s 5] [--out F.json]

This is what a per-solve certificate would cost: the proof is HiGHS's dual bound, and the
time is the price of having it on every step. Prints one line per horizon and a summary,
and writes the same as JSON. Run it on an otherwise idle machine: the times are absolute.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from sampled import sampled_horizons

from resilient_hems.control.mpc.dp import solve_dp
from resilient_hems.control.mpc.milp import MILPOptions, MILPSolver
from resilient_hems.studies.bench.environment import environment, quiet_stdout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bench_json", type=Path)
    ap.add_argument("--case", default="mpc", help="which comparison's samples (mpc, mpc_paper)")
    ap.add_argument("--limit-s", type=float, default=5.0, help="HiGHS time limit per horizon")
    ap.add_argument("--out", type=Path, default=Path("highs_proof.json"))
    args = ap.parse_args()
    result, model, samples, horizons = sampled_horizons(args.bench_json, args.case)
    with quiet_stdout():
        milp = MILPSolver(model, MILPOptions(mip_rel_gap=0.01, time_limit_s=args.limit_s,
                                             threads=1))
    rows = []
    for s, inp in zip(samples, horizons, strict=True):
        dp = solve_dp(model, inp)
        t0 = time.perf_counter()
        plan = milp.solve(inp, start=dp if dp.status == "optimal" else None)
        elapsed = time.perf_counter() - t0
        best = s["best_objective"]
        row = {"step": s["step"], "dp_gap_vs_best": (dp.objective - best) / abs(best),
               "dp_time_s": dp.solve_time_s, "highs_status": plan.status,
               "highs_gap": plan.gap, "highs_time_s": elapsed,
               "highs_gap_vs_best": (plan.objective - best) / abs(best)}
        rows.append(row)
        print(f"step {row['step']:4d}: DP {100 * row['dp_gap_vs_best']:6.3f} % above the best "
              f"J in {1e3 * row['dp_time_s']:3.0f} ms; HiGHS {row['highs_status']} with gap "
              f"{100 * row['highs_gap']:6.3f} % in {1e3 * elapsed:5.0f} ms", flush=True)
    t = np.array([r["highs_time_s"] for r in rows])
    proven = sum(r["highs_status"] == "optimal" for r in rows)
    summary = {"n": len(rows), "n_proven_1pct": proven, "highs_time_median_s": float(
        np.median(t)), "highs_time_max_s": float(t.max()), "limit_s": args.limit_s}
    print(f"proven within 1 %: {proven} of {len(rows)}; HiGHS time median "
          f"{1e3 * summary['highs_time_median_s']:.0f} ms, max {1e3 * t.max():.0f} ms")
    args.out.write_text(json.dumps({"bench_commit": result["commit"], "case": args.case,
                                    "commit": environment()["commit"], "summary": summary,
                                    "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
