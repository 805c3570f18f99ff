"""How the DP's grid and tube trade speed for optimality, on the horizons a ``hems bench``
run sampled: each horizon is rebuilt from the bench JSON (its step and measured state, the
bundled Irma week as a perfect forecast) and solved cold by ``solve_dp`` on every grid
below; J is compared with the best J any method found for that horizon in the bench run.

    python benchmarks/dp_grids.py bench.json [--case mpc] [--out dp_grids.json]

Prints one line per grid (gap vs best: median, max, count above 0.5 % and 1 %; solve
time median and max) and writes the same as JSON. Run it on an otherwise idle machine:
the times are absolute.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from sampled import sampled_horizons

from resilient_hems.control.mpc.dp import DPGrid, RefineGrid, solve_dp

GRIDS = {
    "full range 0.1C x 20Wh (shipped before the tube)": DPGrid(e_step_wh=20.0, guide=None,
                                                               refine=None),
    "full range 0.1C x 2.5Wh, no refinement": DPGrid(e_step_wh=2.5, guide=None,
                                                     max_e_cells=100_000, refine=None),
    "0.1C x 1.25Wh in +-200Wh of 0.2C x 20Wh, no refinement (shipped at 215fa27)":
        DPGrid(refine=None),
    "shipped: the same, refined 0.25Wh in +-300Wh": DPGrid(),
    "shipped grid on the numpy passes (the solver before the kernels)": DPGrid(kernel="numpy"),
    "refinement 0.5Wh": DPGrid(refine=RefineGrid(e_step_wh=0.5)),
    "refinement +-150Wh": DPGrid(refine=RefineGrid(half_width_wh=150.0)),
    "guide 0.2C x 40Wh": DPGrid(guide=(0.2, 40.0)),
    "tube +-400Wh": DPGrid(tube_half_width_wh=400.0),
    "0.05C x 1.25Wh tube": DPGrid(t_step_c=0.05),
    "0.1C x 0.625Wh tube": DPGrid(e_step_wh=0.625),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bench_json", type=Path)
    ap.add_argument("--case", default="mpc", help="which comparison's samples (mpc, mpc_paper)")
    ap.add_argument("--out", type=Path, default=Path("dp_grids.json"))
    args = ap.parse_args()
    result, model, samples, horizons = sampled_horizons(args.bench_json, args.case)
    rows = []
    for label, grid in GRIDS.items():
        gaps, times = [], []
        for s, inp in zip(samples, horizons, strict=True):
            t0 = time.perf_counter()
            plan = solve_dp(model, inp, grid)
            times.append(time.perf_counter() - t0)
            best = s["best_objective"]
            gaps.append((plan.objective - best) / abs(best))
        g, t = np.array(gaps), np.array(times)
        row = {"grid": label, "params": asdict(grid), "n": len(g),
               "gap_median": float(np.median(g)), "gap_max": float(g.max()),
               "n_above_0.5pct": int((g > 0.005).sum()), "n_above_1pct": int((g > 0.01).sum()),
               "time_median_s": float(np.median(t)), "time_max_s": float(t.max())}
        rows.append(row)
        print(f"{label:60s} gap p50 {100 * row['gap_median']:.3f} % max "
              f"{100 * row['gap_max']:.2f} % (>0.5 %: {row['n_above_0.5pct']}, >1 %: "
              f"{row['n_above_1pct']}) | ms p50 {1e3 * row['time_median_s']:.0f} max "
              f"{1e3 * row['time_max_s']:.0f}", flush=True)
    args.out.write_text(json.dumps({"bench_commit": result["commit"], "case": args.case,
                                    "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
