"""A defect of the closed loop's warm-started DP (``WarmDP``) on a large system, fixed by
centring the tube on the previous plan carried to the horizon's end (and checking the
solve against that plan), kept as a check. Size E (5 panels, 4 batteries), 2017-09-12,
1 day, default MPC: before the check the fridge warmed to 23 degC at midday with the
battery 85-100 % full and PV available, every solve said "optimal" with J ~ +8e6, while a
cold ``solve_dp`` of the same horizon gave J = -5123 with the compressor on. Now it prints
0 h/day not served, a maximum of 3.97 degC and no step where the warm solve is worse.
``tests/regression/test_warm_start_large_system.py`` holds the same day in CI.

    python benchmarks/warm_start_defect.py
"""

from __future__ import annotations

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.mpc.dp import solve_dp
from resilient_hems.control.mpc.problem import HorizonInputs, controller_model
from resilient_hems.exogenous import build_exogenous
from resilient_hems.studies.scenario import resolve_scenario, run_scenario
from resilient_hems.systems import PAPER_SIZES

cfg = PAPER_SIZES["E"].apply(ScenarioConfig()).updated(
    simulation={"start": "2017-09-12T00:00:00-05:00", "days": 1.0})
r = run_scenario(resolve_scenario(cfg, "mpc"))
ts, m = r.timeseries, controller_model(cfg)
print("fridge not served h/day", r.metrics["fridge_not_served_h_per_day"],
      "max T", r.metrics["fridge_max_c"])
exo = build_exogenous(cfg)
worse = 0
for k in range(0, 144, 4):
    n = m.n
    inp = HorizonInputs(ts.t_fr_c.iloc[k], ts.e_bat_wh.iloc[k], exo.pv_wh[k:k + n],
                        exo.t_house_c[k:k + n], exo.secondary_wh[k:k + n])
    cold = solve_dp(m, inp).objective
    warm = ts.objective.iloc[k]
    if warm > cold + 1e-6 * abs(cold) + 1e-9:
        worse += 1
        print(f"step {k}: warm (closed loop) J {warm:.1f} vs cold J {cold:.1f}")
print("steps where the closed loop's warm solve is worse than a cold one:", worse)
