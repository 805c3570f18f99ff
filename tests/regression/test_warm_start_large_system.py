"""The warm-started DP on a large system (size E: 5 panels, 4 batteries), the day that
exposed a defect: with the tube's last stage at the previous plan's last energy, the pass
mispriced the states near that edge, and every solve from midday on kept a plan with the
fridge at 20+ degC ("optimal", J ~ +8e6) while a cold solve of the same horizon cooled it
(J ~ -5e3). ``benchmarks/warm_start_defect.py`` prints the comparison."""

from __future__ import annotations

import numpy as np

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.mpc.dp import WarmDP
from resilient_hems.control.mpc.problem import (
    HorizonInputs,
    controller_model,
    objective,
    simulate_model,
)
from resilient_hems.exogenous import build_exogenous
from resilient_hems.systems import PAPER_SIZES

CFG = PAPER_SIZES["E"].apply(ScenarioConfig()).updated(
    simulation={"start": "2017-09-12T00:00:00-05:00", "days": 1.0})


def test_warm_solves_never_fall_behind_the_carried_plan_and_the_food_stays_cold():
    """A perfect-model loop (each horizon starts where the last plan said): Bellman says
    the previous plan one step on is feasible, so no accepted plan may be worse than it by
    more than the stated tolerance, and with this much PV and storage the fridge never
    leaves the band."""
    model = controller_model(CFG)
    exo = build_exogenous(CFG)
    warm, n = WarmDP(model), model.n
    t, e, last = 2.0, float(model.battery.e_hi_wh) * 0.7, None
    repeated = 0
    for k in range(0, 144):
        inputs = HorizonInputs(t, e, exo.pv_wh[k:k + n], exo.t_house_c[k:k + n],
                               exo.secondary_wh[k:k + n])
        plan = warm(inputs)
        assert plan.status == "optimal"
        if last is not None:
            u_fr, u_s = np.append(last.u_fr[1:], 0.0), np.append(last.u_s[1:], 0.0)
            fast = np.append(last.gamma[1:] > 1.0, False)
            g, tf, eb, ok = simulate_model(model, inputs, u_fr, u_s, fast)
            assert ok.all()
            carried = objective(model, u_s, g, tf, eb)
            assert plan.objective <= carried + max(0.01 * abs(carried), 1.0), k
        assert plan.t_fr_c[0] <= model.t_hi_c + 1e-9, (k, plan.t_fr_c[0])
        repeated += int(plan.info["warm_rejected"])
        t, e, last = float(plan.t_fr_c[0]), float(plan.e_bat_wh[0]), plan
    # a tube centred on the carried roll-out needs no cold repeat here (before it, 8 of
    # the 36 solves sampled from midday on were worse than cold ones by ~8e6)
    assert repeated <= 2
