"""Why did a larger size survive less? The default MPC's closed loop from one outage start
of a ``hems survival`` study (its ``config.toml``) for each size named, day by day: the
secondary energy served and the battery at 06:00 (REPRODUCTION.md, "More PV or storage is
not always more survival").

    python benchmarks/size_pair_days.py DIR/config.toml 2017-10-05 --days 4 --sizes A,C
"""

from __future__ import annotations

import argparse

from resilient_hems.config import load_config
from resilient_hems.studies.scenario import resolve_scenario, run_scenario
from resilient_hems.systems import PAPER_SIZES


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", help="the study's config.toml")
    parser.add_argument("start", help="the outage's first day (local midnight)")
    parser.add_argument("--days", type=float, default=4.0)
    parser.add_argument("--sizes", default="A,C")
    args = parser.parse_args()
    base = load_config(args.config).updated(simulation={
        "days": args.days, "start": f"{args.start}T00:00:00-05:00"})
    steps_per_day = round(86400 / base.simulation.step_s)
    for name in args.sizes.split(","):
        ts = run_scenario(resolve_scenario(PAPER_SIZES[name].apply(base), "mpc")).timeseries
        day = [i // steps_per_day for i in range(len(ts))]
        served = ts["secondary_served_wh"].groupby(day).sum()
        at_six = ts["e_bat_wh"].iloc[steps_per_day // 4::steps_per_day]
        print(f"{name}: secondary served by day [Wh] {served.round(0).tolist()}; battery at "
              f"06:00 [Wh] {at_six.round(0).tolist()}; lowest {ts['e_bat_wh'].min():.0f}")


if __name__ == "__main__":
    main()
