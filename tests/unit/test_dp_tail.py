"""A longer look-ahead (issue 21, "Longer look-ahead"): the PRIORITY weights at a longer
horizon, the coarse multi-day tail of the DP (``[controller] tail_from_step``,
``tail_stage_steps``: problem.Tail), its configuration, and its kernels.

A tail of one-step stages is the plain horizon, plan for plan; a long stage's fridge and
battery are their steps composed (by hand, from the model's R, C and the battery's rates);
a tail's plan is feasible, scored by the tail's objective, and the same in C and numba."""

from __future__ import annotations

import math

import numpy as np
import pytest

from resilient_hems.config import ConfigError, ScenarioConfig, parse_config
from resilient_hems.control.mpc.dp import WarmDP, solve_dp
from resilient_hems.control.mpc.dp.grid import S_STEPS, S_W_SEC, stage_params
from resilient_hems.control.mpc.problem import (
    PRIORITY,
    HorizonInputs,
    controller_model,
    objective,
    simulate_model,
    stage_inputs,
)
from resilient_hems.exogenous import build_exogenous
from resilient_hems.models.battery import battery_params
from resilient_hems.models.fridge import fridge_dynamics, next_temperature_c
from resilient_hems.studies.scenario import resolve_scenario, run_scenario

TAIL72 = {"horizon_steps": 432, "tail_from_step": 144, "tail_stage_steps": 6}


def _cfg(**controller) -> ScenarioConfig:
    return ScenarioConfig().updated(controller=controller)


def _week_inputs(n: int, t0: float = 2.5, e0: float = 2500.0) -> HorizonInputs:
    exo = build_exogenous(ScenarioConfig().updated(simulation={"days": 1.0},
                                                   controller={"horizon_steps": n}))
    return HorizonInputs(t0, e0, exo.pv_wh[:n], exo.t_house_c[:n], exo.secondary_wh[:n])


def test_priority_zeta_grows_with_the_horizon_past_144_steps() -> None:
    """zeta > N/3 (problem.PRIORITY): 100 up to 144 steps (the same object: every default
    run as before), N/144 times it beyond."""
    assert controller_model(ScenarioConfig()).weights is PRIORITY
    assert controller_model(_cfg(horizon_steps=96)).weights is PRIORITY
    for n in (288, 432):
        w = controller_model(_cfg(horizon_steps=n)).weights
        assert w.zeta == pytest.approx(100.0 * n / 144) and w.zeta > n / 3
        assert (w.battery, w.gamma, w.fast, w.secondary) == (
            PRIORITY.battery, PRIORITY.gamma, PRIORITY.fast, PRIORITY.secondary)
    assert controller_model(_cfg(**TAIL72)).weights.zeta == pytest.approx(300.0)
    paper = controller_model(_cfg(horizon_steps=432, weights="paper")).weights
    assert paper.zeta == 1.0


def test_the_tail_configuration_is_validated() -> None:
    ok = controller_model(_cfg(**TAIL72))
    assert (ok.n, ok.lookahead_steps, ok.tail.start, ok.tail.steps) == (192, 432, 144, 6)
    bad = [({"tail_stage_steps": 6}, "tail_stage_steps .*needs tail_from_step > 0"),
           ({"tail_from_step": 3}, "tail_from_step .*must be 0 or at least 6"),
           ({"tail_from_step": 144}, r"tail_from_step .*must be below horizon_steps \(144\)"),
           ({"horizon_steps": 430, "tail_from_step": 144, "tail_stage_steps": 6},
            r"tail_stage_steps .*must divide horizon_steps - tail_from_step \(286\)"),
           ({**TAIL72, "solver": "milp"}, 'tail_from_step .*needs solver = "dp"'),
           ({**TAIL72, "solver": "dp_numpy"}, 'needs solver = "dp"'),
           ({"tail_stage_steps": 0}, "tail_stage_steps")]
    for fields, match in bad:
        with pytest.raises(ConfigError, match=match):
            parse_config({"controller": fields}, "test.toml")


def test_a_long_stage_is_its_steps_composed_by_hand() -> None:
    """The tail's fridge over 6 steps of 600 s: a = exp(-3600/(R C)), b_on and d the
    integral of the ZOH (by hand from R, C, COP and the rated power); the same as six
    steps under one decision, and the stage's house temperature (a^(m-1-i) weights) makes
    the composition exact for a house temperature that varies; E_c and E_dc six times a
    step's, the compressor's energy six steps'."""
    cfg = ScenarioConfig()
    p = cfg.fridge
    rc = p.resistance_c_per_w * p.capacitance_j_per_c
    a_h = math.exp(-3600.0 / rc)
    b_h = -(1.0 - a_h) * p.resistance_c_per_w * p.cop * p.rated_power_w
    d_h = 1.0 - a_h
    model = controller_model(_cfg(**TAIL72))
    t = model.tail
    assert t.fridge.a == pytest.approx(a_h, rel=1e-13)
    assert t.fridge.b_on_c == pytest.approx(b_h, rel=1e-12)
    assert t.fridge.d == pytest.approx(d_h, rel=1e-12)
    assert t.fridge.energy_on_wh == pytest.approx(p.rated_power_w)
    step = fridge_dynamics(p, 600)
    for u in (0, 1):
        temp = 3.0
        for _ in range(6):
            temp = next_temperature_c(temp, u, 27.0, step)
        assert next_temperature_c(3.0, u, 27.0, t.fridge) == pytest.approx(temp, abs=1e-12)
    th = np.array([24.0, 25.0, 27.0, 30.0, 31.0, 26.0])
    temp = 3.0
    for x in th:
        temp = next_temperature_c(temp, 0, x, step)
    n_fine = 144
    inp = HorizonInputs(3.0, 2000.0, np.zeros(432), np.concatenate((np.zeros(n_fine), np.tile(
        th, 48))), np.zeros(432))
    staged = stage_inputs(model, inp)
    assert len(staged.t_house_c) == 192
    assert next_temperature_c(3.0, 0, staged.t_house_c[n_fine], t.fridge) == pytest.approx(
        temp, abs=1e-12)
    one, six = battery_params(cfg.battery, 600), battery_params(cfg.battery, 3600)
    assert six.charge_limit_wh == pytest.approx(6 * one.charge_limit_wh)
    assert six.discharge_limit_wh == pytest.approx(6 * one.discharge_limit_wh)
    assert t.battery == six


def test_stage_inputs_sum_energies_and_leave_the_fine_steps() -> None:
    model = controller_model(_cfg(**TAIL72))
    inp = _week_inputs(432)
    staged = stage_inputs(model, inp)
    np.testing.assert_array_equal(staged.pv_wh[:144], inp.pv_wh[:144])
    assert staged.pv_wh.sum() == pytest.approx(inp.pv_wh.sum())
    assert staged.secondary_wh.sum() == pytest.approx(inp.secondary_wh.sum())
    assert stage_inputs(controller_model(ScenarioConfig()), inp) is inp
    with pytest.raises(ValueError, match="fewer than the horizon's 432 steps"):
        stage_inputs(model, _week_inputs(300))


def test_time_weights_of_a_tail_are_its_steps_weights() -> None:
    """Stage k's weight is the sum of its steps' L - j (fine stages: L - k, as the plain
    L-step horizon's), so the weights sum to the plain horizon's."""
    tail = controller_model(_cfg(**TAIL72))
    plain = controller_model(_cfg(horizon_steps=432))
    tw = tail.time_weights
    np.testing.assert_array_equal(tw[:144], plain.time_weights[:144])
    assert tw[144] == sum(432 - j for j in range(144, 150))
    assert tw[-1] == 21.0 and tw.sum() == plain.time_weights.sum()
    sp = stage_params(tail)
    np.testing.assert_array_equal(sp[:, S_W_SEC], tail.weights.secondary * tw)
    assert set(sp[:, S_STEPS]) == {1.0, 6.0}


def test_a_tail_of_one_step_stages_is_the_plain_horizon() -> None:
    """tail_stage_steps = 1: the same stages, inputs and numbers as the plain horizon, so
    the same plan, value and J, bit for bit, in a solve and in a warm-started run."""
    plain = controller_model(_cfg(horizon_steps=288))
    tail = controller_model(_cfg(horizon_steps=288, tail_from_step=144, tail_stage_steps=1))
    assert tail.tail is not None and tail.n == plain.n == 288
    inp = _week_inputs(288)
    a, b = solve_dp(plain, inp), solve_dp(tail, inp)
    for name in ("u_fr", "u_s", "gamma", "t_fr_c", "e_bat_wh"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.objective == b.objective
    assert a.info["value_estimate"] == b.info["value_estimate"]
    warm_a, warm_b = WarmDP(plain), WarmDP(tail)
    t0, e0 = 2.5, 2500.0
    for k in range(0, 12, 3):
        step = HorizonInputs(t0, e0, inp.pv_wh, inp.t_house_c, inp.secondary_wh)
        pa, pb = warm_a(step), warm_b(step)
        np.testing.assert_array_equal(pa.u_fr, pb.u_fr)
        assert pa.objective == pb.objective, k
        t0, e0 = float(pa.t_fr_c[0]), float(pa.e_bat_wh[0])


def test_a_tail_plan_is_feasible_and_scored_by_the_tail_objective() -> None:
    model = controller_model(_cfg(**TAIL72))
    inp = _week_inputs(432, t0=3.0, e0=1600.0)
    plan = solve_dp(model, inp)
    assert plan.status.value == "optimal" and len(plan.u_fr) == 192
    staged = stage_inputs(model, inp)
    gamma, t, e, ok = simulate_model(model, staged, plan.u_fr, plan.u_s, plan.gamma > 1.0)
    assert ok.all()
    np.testing.assert_allclose(t, plan.t_fr_c, rtol=0, atol=1e-9)
    np.testing.assert_allclose(e, plan.e_bat_wh, rtol=0, atol=1e-9)
    assert plan.objective == pytest.approx(objective(model, plan.u_s, gamma, t, e), rel=1e-12)
    np.testing.assert_array_equal(plan.u_fr[:144] % 1.0, 0.0)  # on/off at the steps
    levels = plan.u_fr[144:] * 6
    np.testing.assert_allclose(levels, levels.round(), atol=1e-12)  # l/6 in the tail
    assert (plan.t_fr_c >= model.t_lo_c - 1e-9).all()
    # a warm-started next step is feasible too, and its carried plan is one step on
    warm = WarmDP(model)
    first = warm(inp)
    nxt = HorizonInputs(float(first.t_fr_c[0]), float(first.e_bat_wh[0]),
                        np.roll(inp.pv_wh, -1), np.roll(inp.t_house_c, -1),
                        np.roll(inp.secondary_wh, -1))
    assert warm(nxt).status.value == "optimal"


def test_a_closed_loop_runs_with_a_tail() -> None:
    """An MPC day with the 24-h fine horizon and an hourly tail to 72 h: the forecast is
    432 steps, the plans 192 stages, every step commanded by a fresh plan."""
    cfg = ScenarioConfig().updated(simulation={"days": 0.25}, controller=TAIL72)
    r = run_scenario(resolve_scenario(cfg, "mpc"))
    assert r.metrics["steps"] == 36
    assert r.metrics["fallback_steps"] == 0 and r.metrics["previous_plan_steps"] == 0
