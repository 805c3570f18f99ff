"""The MILP on HiGHS against an exhaustive enumeration of the same problem, and its
in-place updates against a model built afresh."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.mpc.milp import MILPOptions, MILPSolver
from resilient_hems.control.mpc.problem import (
    PAPER,
    HorizonInputs,
    controller_model,
    objective,
    simulate_model,
)

N = 6
EXACT = MILPOptions(mip_rel_gap=0.0, time_limit_s=30.0)


def _inputs(seed: int) -> HorizonInputs:
    rng = np.random.default_rng(seed)
    return HorizonInputs(
        t_fr0_c=float(rng.uniform(1.5, 4.5)),
        e_bat0_wh=float(rng.uniform(1100.0, 5300.0)),
        pv_wh=rng.uniform(0.0, 130.0, N) * (rng.random(N) < 0.6),
        t_house_c=rng.uniform(26.0, 31.0, N),
        secondary_wh=np.where(rng.random(N) < 0.6, 51.33, 0.0),
    )


def _enumerate(model, inp) -> float:
    """Best J over all on/off sequences; the battery takes the whole PV surplus (the best
    choice whenever stored energy is worth more than the charging penalty, as here)."""
    best = np.inf
    for bits in itertools.product((0, 1), repeat=2 * N):
        u_fr = np.array(bits[:N], dtype=float)
        u_s = np.array(bits[N:], dtype=float) * (inp.secondary_wh > 0)
        gamma, t, e, ok = simulate_model(model, inp, u_fr, u_s)
        if ok.all():
            best = min(best, objective(model, u_s, gamma, t, e))
    return best


@pytest.mark.parametrize("weights", ["priority", "paper"])
@pytest.mark.parametrize("seed", range(4))
def test_milp_matches_enumeration(weights, seed):
    model = dataclasses.replace(
        controller_model(ScenarioConfig().updated(controller={"weights": weights})), n=N
    )
    inp = _inputs(seed)
    plan = MILPSolver(model, EXACT).solve(inp)
    assert plan.status == "optimal"
    expected = _enumerate(model, inp)
    assert plan.objective == pytest.approx(expected, rel=1e-7, abs=1e-6)
    # the plan respects the model: states follow the dynamics of its own decisions
    _, t, e, ok = simulate_model(model, inp, plan.u_fr, plan.u_s)
    np.testing.assert_allclose(plan.e_bat_wh, e, atol=1e-5)
    assert ok.all()
    np.testing.assert_allclose(plan.t_fr_c, t, atol=1e-6)


def test_in_place_update_equals_fresh_build():
    model = dataclasses.replace(controller_model(ScenarioConfig()), n=N)
    reused = MILPSolver(model, EXACT)
    for seed in range(3):
        inp = _inputs(10 + seed)
        a = reused.solve(inp)
        b = MILPSolver(model, EXACT).solve(inp)
        assert a.objective == pytest.approx(b.objective, rel=1e-9, abs=1e-9)


def test_mip_start_is_accepted_and_never_worsens():
    model = dataclasses.replace(controller_model(ScenarioConfig()), n=N, weights=PAPER)
    inp = _inputs(3)
    solver = MILPSolver(model, EXACT)
    cold = solver.solve(inp)
    warm = solver.solve(inp, start=cold)
    assert warm.objective == pytest.approx(cold.objective, rel=1e-9)


def test_infeasible_start_state_reports_no_solution():
    # the fridge already below its hard lower bound cannot be brought back in one step
    # without the hard constraint T >= 0 being violated at step 1 -> infeasible
    model = dataclasses.replace(controller_model(ScenarioConfig()), n=N)
    inp = dataclasses.replace(_inputs(0), t_fr0_c=-30.0)
    plan = MILPSolver(model, EXACT).solve(inp)
    assert plan.status != "optimal"
    assert np.isnan(plan.objective)
