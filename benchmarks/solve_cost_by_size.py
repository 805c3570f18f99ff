"""Does a solve cost more on a larger system? The default MPC's closed loop for one day of
the bundled year per size, then its recorded states re-solved in this process by a fresh
warm-started DP, one size after the other: grid cells evaluated per solve (the solver's own
count, independent of the machine's load), passes, warm starts rejected, and this thread's
CPU ms per solve (comparable between the sizes of one run only).

    python benchmarks/solve_cost_by_size.py --start 2017-07-01 --sizes A,D
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.mpc.dp import WarmDP
from resilient_hems.control.mpc.problem import controller_model
from resilient_hems.exogenous import build_exogenous
from resilient_hems.studies.bench.sampling import horizon_at
from resilient_hems.studies.scenario import resolve_scenario, run_scenario
from resilient_hems.systems import PAPER_SIZES
from resilient_hems.weather.reading import BUNDLED_YEAR


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--start", default="2017-07-01", help="local midnight of this day")
    parser.add_argument("--sizes", default="A,D")
    args = parser.parse_args()
    base = ScenarioConfig().updated(weather={"path": BUNDLED_YEAR}, simulation={
        "days": 1.0, "start": f"{args.start}T00:00:00-05:00"})
    for name in args.sizes.split(","):
        cfg = PAPER_SIZES[name].apply(base)
        scenario = resolve_scenario(cfg, "mpc")
        ts = run_scenario(scenario).timeseries
        model = controller_model(scenario.config)
        exo = build_exogenous(scenario.config)
        dp, n = WarmDP(model), model.n
        cells, passes, rejected = [], [], 0.0
        t0 = time.thread_time()
        for k in range(len(ts)):
            plan = dp(horizon_at(exo, ts, k, n))
            cells.append(plan.info["n_states"])
            passes.append(plan.info["n_passes"])
            rejected += plan.info.get("warm_rejected", 0.0)
        ms = 1e3 * (time.thread_time() - t0) / len(ts)
        b = model.battery
        print(f"{args.start} size {name}: {np.mean(cells) / 1e6:.2f} million cells a solve, "
              f"{np.mean(passes):.2f} passes, {rejected:.0f} warm starts rejected, "
              f"{ms:.2f} CPU ms a solve; battery {ts['e_bat_wh'].min():.0f}-"
              f"{ts['e_bat_wh'].max():.0f} Wh of {b.e_lo_wh:.0f}-{b.e_hi_wh:.0f}")


if __name__ == "__main__":
    main()
