"""Unit tests of the dynamic-programming MPC solver against independent expectations.

The reference for optimality is exhaustive enumeration of every decision sequence, each
scored by ``problem.simulate_model`` and ``problem.objective`` (which the DP does not use
to make its choices); the hand case is worked out from the fridge model's numbers.
"""

from __future__ import annotations

import dataclasses
import itertools
import statistics

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.mpc.dp import (
    DEFAULT_GRID,
    DPGrid,
    RefineGrid,
    WarmDP,
    refine_plan,
    solve_dp,
)
from resilient_hems.control.mpc.problem import (
    PAPER,
    ControllerModel,
    HorizonInputs,
    Plan,
    Weights,
    controller_model,
    objective,
    simulate_model,
)

BASE = controller_model(ScenarioConfig().updated(controller={"controller_model": "paper"}))
LOSS_AWARE = controller_model(
    ScenarioConfig().updated(controller={"controller_model": "loss_aware"})
)
SECONDARY_WH = 51.33
FINE = DPGrid(t_step_c=0.02, e_step_wh=5.0, t_coarse_step_c=0.02, guide=None)
"""One pass over the whole battery range: the grid the brute-force comparisons test."""


def _random_inputs(rng: np.random.Generator, n: int, regime: str) -> HorizonInputs:
    """Random but plausible inputs: "mixed", "tight" (nearly empty battery, little PV,
    warm fridge: the fridge, secondary and battery limits trade off) or "sunny" (PV up to
    300 Wh/step so the fast mode matters, battery near full so charges are clipped)."""
    lo, hi = BASE.battery.e_lo_wh, BASE.battery.e_hi_wh
    if regime == "tight":
        e0, t0 = lo + rng.uniform(0.0, 250.0), rng.uniform(3.5, 5.0)
        pv = rng.uniform(0.0, 130.0, n) * (rng.random(n) < 0.3)
        sec = np.where(rng.random(n) < 0.8, SECONDARY_WH, 0.0)
    else:
        e_choice = rng.integers(3)
        if e_choice == 0:
            e0 = lo + rng.uniform(0.0, 150.0)
        elif e_choice == 1 or regime == "sunny":
            e0 = hi - rng.uniform(0.0, 300.0)
        else:
            e0 = rng.uniform(lo, hi)
        t0 = rng.uniform(1.0, 5.0)
        pv_max = 300.0 if regime == "sunny" else 130.0
        pv = rng.uniform(0.0, pv_max, n) * (rng.random(n) < 0.7)
        sec = np.where(rng.random(n) < 0.5, SECONDARY_WH, 0.0)
    return HorizonInputs(
        t_fr0_c=float(t0),
        e_bat0_wh=float(e0),
        pv_wh=pv,
        t_house_c=rng.uniform(25.0, 32.0, n),
        secondary_wh=sec,
    )


def _brute_force(model: ControllerModel, inputs: HorizonInputs,
                 u_fr: np.ndarray | None = None) -> float:
    """Best feasible J over every (u_fr, u_s, fast) sequence, scored by simulate_model;
    with ``u_fr`` given, over every (u_s, fast) sequence with that compressor schedule."""
    normal = min(1.0, model.gamma_max) * model.battery.charge_limit_wh
    options = []
    for k in range(model.n):
        opts = []
        for fr in (0, 1) if u_fr is None else (int(u_fr[k]),):
            for u_s in (0, 1) if inputs.secondary_wh[k] > 0 else (0,):
                opts.append((fr, u_s, False))
                load = fr * model.fridge.energy_on_wh + u_s * inputs.secondary_wh[k]
                if inputs.pv_wh[k] - load / model.eta_inverter > normal:
                    opts.append((fr, u_s, True))
        options.append(opts)
    best = np.inf
    for seq in itertools.product(*options):
        a = np.array(seq, dtype=float)
        gamma, t, e, ok = simulate_model(model, inputs, a[:, 0], a[:, 1], a[:, 2] > 0)
        if ok.all():
            best = min(best, objective(model, a[:, 1], gamma, t, e))
    return best


def _assert_consistent(model: ControllerModel, inputs: HorizonInputs, plan) -> None:
    """The plan is the model's rollout of its decisions and J is its objective."""
    assert set(np.unique(plan.u_fr)) <= {0.0, 1.0}
    assert set(np.unique(plan.u_s)) <= {0.0, 1.0}
    assert np.all(plan.u_s[np.asarray(inputs.secondary_wh) == 0] == 0)
    fast = plan.gamma > min(1.0, model.gamma_max) + 1e-12
    gamma, t, e, ok = simulate_model(model, inputs, plan.u_fr, plan.u_s, fast)
    np.testing.assert_allclose(plan.gamma, gamma, rtol=0, atol=1e-12)
    np.testing.assert_allclose(plan.t_fr_c, t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(plan.e_bat_wh, e, rtol=0, atol=1e-9)
    assert plan.objective == pytest.approx(
        objective(model, plan.u_s, plan.gamma, plan.t_fr_c, plan.e_bat_wh), rel=1e-12, abs=1e-9
    )
    if plan.status == "optimal":
        assert ok.all()


def _assert_feasible(model: ControllerModel, plan) -> None:
    assert plan.status == "optimal"
    assert np.all(plan.t_fr_c >= model.t_lo_c - 1e-9)
    assert np.all(plan.e_bat_wh >= model.battery.e_lo_wh - 1e-9)
    assert np.all(plan.e_bat_wh <= model.battery.e_hi_wh + 1e-9)
    assert np.all(plan.gamma >= model.gamma_min - 1e-12)
    assert np.all(plan.gamma <= model.gamma_max + 1e-12)
    discharge = np.maximum(-plan.gamma, 0.0) * model.battery.charge_limit_wh
    assert np.all(discharge <= model.battery.discharge_limit_wh + 1e-9)


# Cases: (seed, N, regime, model, weights); each enumeration stays below ~2^15 sequences.
CASES = [
    (0, 4, "mixed", "paper", "priority"),
    (1, 5, "mixed", "paper", "priority"),
    (2, 6, "mixed", "paper", "priority"),
    (3, 7, "mixed", "paper", "priority"),
    (4, 6, "mixed", "paper", "paper"),
    (5, 6, "mixed", "loss_aware", "priority"),
    (6, 7, "mixed", "loss_aware", "priority"),
    (7, 6, "mixed", "loss_aware", "paper"),
    (8, 5, "sunny", "paper", "priority"),
    (9, 6, "sunny", "paper", "priority"),
    (10, 5, "sunny", "loss_aware", "priority"),
    (11, 6, "sunny", "loss_aware", "priority"),
    (12, 5, "sunny", "paper", "paper"),
    (13, 6, "tight", "paper", "priority"),
    (14, 6, "tight", "paper", "paper"),
]


def _case(seed, n, regime, model_kind, weights):
    base = BASE if model_kind == "paper" else LOSS_AWARE
    model = dataclasses.replace(base, n=n, weights=PAPER if weights == "paper" else base.weights)
    return model, _random_inputs(np.random.default_rng(seed), n, regime)


@pytest.mark.parametrize(("seed", "n", "regime", "model_kind", "weights"), CASES)
def test_matches_brute_force(seed, n, regime, model_kind, weights):
    model, inputs = _case(seed, n, regime, model_kind, weights)
    best = _brute_force(model, inputs)
    assert np.isfinite(best)  # (0, 0) is always feasible with these inputs
    plan = solve_dp(model, inputs, FINE)
    _assert_feasible(model, plan)
    _assert_consistent(model, inputs, plan)
    # The forward pass scores every action at its exact successor, so the plan loses only
    # where the interpolated V_{k+1} misranks two actions. The battery term and the slack
    # (t_hi is a node) interpolate exactly; what is left is V's kinks between nodes, whose
    # interpolation error on a 0.02 degC x 5 Wh grid is far below the cost differences of
    # these short horizons: we allow 1e-3 |J*| + 1e-3 (the observed gap is 0).
    assert plan.objective >= best - 1e-9 * (1 + abs(best))  # nothing beats enumeration
    assert plan.objective <= best + 1e-3 * abs(best) + 1e-3


@pytest.mark.parametrize("seed", [36, 15, 1, 2])
def test_near_empty_battery_costs_at_most_one_secondary_step(seed):
    """Known limitation of any fixed grid: V jumps where the battery can just afford one
    more run, and linear interpolation across the jump misprices states within an E cell
    of it (seed 36 needs E resolved to 0.2 Wh above e_lo). The loss observed on a 5 Wh grid
    is one secondary step, i.e. at most secondary_w N, never a hard limit."""
    model, inputs = _case(seed, 6, "tight", "loss_aware", "priority")
    best = _brute_force(model, inputs)
    plan = solve_dp(model, inputs, FINE)
    _assert_feasible(model, plan)
    assert best - 1e-9 <= plan.objective <= best + model.weights.secondary * model.n


@pytest.mark.parametrize("seed", range(4))
def test_default_grid_matches_brute_force(seed):
    model, inputs = _case(100 + seed, 6, "mixed", "paper", "priority")
    best = _brute_force(model, inputs)
    plan = solve_dp(model, inputs)
    _assert_feasible(model, plan)
    assert plan.objective <= best + 1e-3 * abs(best) + 1e-3


def test_hand_case_runs_fridge_first():
    """N = 3, no PV, house 30 degC, T0 = 4.5 degC: cool now, idle, cool again."""
    model = dataclasses.replace(BASE, n=3)
    a, b, d = model.fridge.a, model.fridge.b_on_c, model.fridge.d
    t0, th = 4.5, 30.0
    inputs = HorizonInputs(t0, 3000.0, np.zeros(3), np.full(3, th), np.zeros(3))
    # step 0: running is feasible (T1 = 1.82 >= 0); idling would give T1 = 5.63, a slack
    # of 1.63 degC at weight zeta (N - 0) = 300, i.e. 489, against 41.67 Wh of battery
    # worth 0.004 -- so the fridge runs.
    t1_on = a * t0 + b + d * th
    t1_off = a * t0 + d * th
    assert t1_on == pytest.approx(1.8217, abs=1e-3) and t1_on >= model.t_lo_c
    assert model.weights.zeta * 3 * (t1_off - model.t_hi_c) > 400
    # step 1: running again would freeze (a T1 + b + d th < 0), so it idles
    assert a * t1_on + b + d * th < model.t_lo_c
    t2 = a * t1_on + d * th
    # step 2: idling ends at 4.27 degC (slack 27 at weight 1), running at 0.46 degC
    assert a * t2 + d * th > model.t_hi_c
    assert a * t2 + b + d * th >= model.t_lo_c
    plan = solve_dp(model, inputs)
    _assert_feasible(model, plan)
    np.testing.assert_array_equal(plan.u_fr, [1.0, 0.0, 1.0])
    np.testing.assert_array_equal(plan.u_s, [0.0, 0.0, 0.0])
    assert plan.t_fr_c.max() <= model.t_hi_c
    expected = -model.weights.battery * (3 * 3000.0 - 3 * model.fridge.energy_on_wh
                                         - model.fridge.energy_on_wh)
    assert plan.objective == pytest.approx(expected, abs=1e-9)
    assert plan.info["value_estimate"] == pytest.approx(plan.objective, abs=1e-3)


def test_empty_battery_at_night_keeps_fridge_off():
    """At e_lo with no PV nothing can be drawn: the only feasible plan is all off."""
    model = dataclasses.replace(BASE, n=6)
    inputs = HorizonInputs(4.5, model.battery.e_lo_wh, np.zeros(6), np.full(6, 30.0),
                           np.full(6, SECONDARY_WH))
    plan = solve_dp(model, inputs)
    _assert_feasible(model, plan)
    assert plan.u_fr.sum() == 0 and plan.u_s.sum() == 0
    np.testing.assert_allclose(plan.e_bat_wh, model.battery.e_lo_wh)


def test_rejects_weights_that_favour_spilling():
    model = dataclasses.replace(BASE, n=3, weights=Weights(1.0, 1e-4, 1.0, 0.0, 1.0))
    inputs = HorizonInputs(2.0, 3000.0, np.zeros(3), np.full(3, 30.0), np.zeros(3))
    with pytest.raises(ValueError, match="spilling"):
        solve_dp(model, inputs)


def test_grid_validation():
    with pytest.raises(ValueError, match="t_step_c"):
        DPGrid(t_step_c=0.0)
    with pytest.raises(ValueError, match="guide"):
        DPGrid(guide=(0.2, 0.0))
    with pytest.raises(ValueError, match="tube_half_width_wh"):
        DPGrid(tube_half_width_wh=-1.0)
    with pytest.raises(ValueError, match="dtype"):
        DPGrid(dtype="float16")  # type: ignore[arg-type]


@st.composite
def _problems(draw):
    n = draw(st.integers(1, 24))
    kind = draw(st.sampled_from(["paper", "loss_aware"]))
    base = BASE if kind == "paper" else LOSS_AWARE
    weights = draw(st.sampled_from([base.weights, PAPER]))
    pv = draw(st.lists(st.just(0.0) | st.floats(0.0, 300.0), min_size=n, max_size=n))
    th = draw(st.lists(st.floats(20.0, 35.0), min_size=n, max_size=n))
    sec = draw(st.lists(st.sampled_from([0.0, 8.0, 43.33, SECONDARY_WH]), min_size=n,
                        max_size=n))
    t0 = draw(st.floats(0.0, 8.0))
    e0 = draw(st.floats(base.battery.e_lo_wh, base.battery.e_hi_wh))
    model = dataclasses.replace(base, n=n, weights=weights)
    return model, HorizonInputs(t0, e0, np.asarray(pv, float), np.asarray(th), np.asarray(sec))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_problems(), st.sampled_from([DPGrid(), DPGrid(0.2, 40.0, guide=None),
                                     DPGrid(dtype="float64"), DPGrid(tube_half_width_wh=15.0)]))
def test_plan_is_feasible_and_consistent(problem, grid):
    model, inputs = problem
    plan = solve_dp(model, inputs, grid)
    _assert_feasible(model, plan)
    _assert_consistent(model, inputs, plan)
    assert np.isfinite(plan.info["value_estimate"])
    # sanity bound (not a theorem): never clearly worse than the always-feasible all-off plan
    off = np.zeros(model.n)
    gamma, t, e, _ = simulate_model(model, inputs, off, off)
    j_off = objective(model, off, gamma, t, e)
    assert plan.objective <= j_off + 1e-3 * abs(j_off) + 1.0


def _day_inputs(model: ControllerModel) -> HorizonInputs:
    """Midnight start: sine-day PV peaking at 125 Wh/step, house ~29 degC, fans and lights."""
    hour = np.arange(model.n) / 6.0
    pv = np.clip(125.0 * np.sin(np.pi * (hour - 6.0) / 12.0), 0.0, None)
    t_house = 29.0 + 1.5 * np.sin(2 * np.pi * (hour - 9.0) / 24.0)
    sec = np.where((hour >= 21) | (hour < 9), SECONDARY_WH, np.where(hour >= 18, 8.0, 0.0))
    return HorizonInputs(2.0, 5400.0, pv, t_house, sec)


def test_full_horizon_day(capsys):
    model = BASE
    inputs = _day_inputs(model)
    times = []
    for _ in range(10):
        plan = solve_dp(model, inputs)
        times.append(plan.solve_time_s)
    _assert_feasible(model, plan)
    _assert_consistent(model, inputs, plan)
    # all secondary demand served, fridge in its band, estimate close to the realised J
    assert plan.u_s.sum() == np.count_nonzero(inputs.secondary_wh)
    assert plan.t_fr_c.max() <= model.t_hi_c + 1e-9
    assert plan.info["value_estimate"] == pytest.approx(plan.objective, rel=1e-4)
    finer = solve_dp(model, inputs, DPGrid(0.05, 1.25, tube_half_width_wh=500.0))
    assert plan.objective <= finer.objective + 1e-4 * abs(finer.objective)
    with capsys.disabled():
        print(f"\n[dp] N=144 day case: median {1e3 * statistics.median(times):.1f} ms, "
              f"J = {plan.objective:.4f}, states = {plan.info['n_states']:.0f}")


GUIDE_ONLY = DPGrid(t_step_c=0.2, e_step_wh=20.0, guide=None)
"""The default grid's guide pass on its own."""


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_problems())
def test_two_passes_never_worse_than_the_guide_alone(problem):
    model, inputs = problem
    guide = solve_dp(model, inputs, GUIDE_ONLY)
    plan = solve_dp(model, inputs)
    assert (plan.status == "optimal") >= (guide.status == "optimal")
    if guide.status == "optimal":
        assert plan.objective <= guide.objective + 1e-9 * (1.0 + abs(guide.objective))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_problems())
def test_a_tube_wider_than_the_battery_is_the_full_range_pass(problem):
    """The tube pass shifts every stage's columns by its own offset; with a tube wider than
    the battery every stage holds all columns and the pass must equal the one-pass solve on
    the same grid (unless the guide's plan was better, which is then returned)."""
    model, inputs = problem
    grid = DPGrid(t_step_c=0.2, e_step_wh=20.0, guide=None)
    full = solve_dp(model, inputs, grid)
    tube = solve_dp(model, inputs, dataclasses.replace(grid, guide=(0.2, 40.0),
                                                       tube_half_width_wh=1e5))
    if tube.info["from_guide"]:
        assert tube.objective <= full.objective + 1e-9 * (1.0 + abs(full.objective))
    else:
        np.testing.assert_array_equal(tube.u_fr, full.u_fr)
        np.testing.assert_array_equal(tube.u_s, full.u_s)
        assert tube.objective == full.objective
        assert tube.info["value_estimate"] == pytest.approx(full.info["value_estimate"],
                                                            rel=1e-6, abs=1e-6)


def _irma_night() -> tuple[ControllerModel, HorizonInputs]:
    """Step 126 of the bundled Irma week (21:00 on day 1) at the state the shipped MPC
    reached there: the battery cannot carry every fan and light through the night, so the
    value of the battery jumps at every "one more run" level."""
    from resilient_hems.exogenous import build_exogenous

    cfg = ScenarioConfig().updated(simulation={"days": 2.0})
    exo = build_exogenous(cfg)
    model = controller_model(cfg)
    k, n = 126, model.n
    return model, HorizonInputs(1.55, 2097.4, exo.pv_wh[k:k + n], exo.t_house_c[k:k + n],
                                exo.secondary_wh[k:k + n])


def test_tube_pass_removes_the_coarse_grids_cliff_error_at_night():
    """A full-range pass at 20 Wh (the grid shipped before the tube) serves the same number
    of fans and lights later in the night than it could, > 1 % worse in J; the shipped two
    passes match a full-range pass at the tube's own 1.25 Wh spacing. Re-solving the old
    plan's secondary schedule on the refinement's 0.25 Wh battery grid (its compressor
    schedule fixed) recovers all but 0.1 % of that loss."""
    model, inputs = _irma_night()
    exact = solve_dp(model, inputs, DPGrid(guide=None, max_e_cells=10_000, refine=None))
    shipped = solve_dp(model, inputs)
    old = solve_dp(model, inputs, DPGrid(e_step_wh=20.0, guide=None, refine=None))
    old_refined = solve_dp(model, inputs, DPGrid(e_step_wh=20.0, guide=None))
    for plan in (exact, shipped, old, old_refined):
        _assert_feasible(model, plan)
    assert shipped.objective <= exact.objective + 1e-3 * abs(exact.objective)
    assert old.objective > exact.objective + 1e-2 * abs(exact.objective)
    assert old_refined.info["refined"] == 1.0
    np.testing.assert_array_equal(old_refined.u_fr, old.u_fr)
    assert old_refined.objective <= exact.objective + 1e-3 * abs(exact.objective)


def _next_horizon(model: ControllerModel, inputs: HorizonInputs, plan, k: int = 126
                  ) -> HorizonInputs:
    """The horizon one step later, at the state the plan predicted (a perfect plant)."""
    from resilient_hems.exogenous import build_exogenous

    exo = build_exogenous(ScenarioConfig().updated(simulation={"days": 2.0}))
    n = model.n
    return HorizonInputs(float(plan.t_fr_c[0]), float(plan.e_bat_wh[0]),
                         exo.pv_wh[k + 1:k + 1 + n], exo.t_house_c[k + 1:k + 1 + n],
                         exo.secondary_wh[k + 1:k + 1 + n])


def test_warm_start_follows_the_previous_plan_and_skips_the_guide_pass():
    model, inputs = _irma_night()
    warm = WarmDP(model)
    first = warm(inputs)
    cold_first = solve_dp(model, inputs)
    np.testing.assert_array_equal(first.u_s, cold_first.u_s)  # nothing to follow yet
    assert first.info["n_passes"] >= 2  # the guide pass ran
    nxt = _next_horizon(model, inputs, first)
    second = warm(nxt)
    _assert_feasible(model, second)
    _assert_consistent(model, nxt, second)
    assert second.info["n_passes"] == 1 and second.info["from_guide"] == 0
    # Bellman: the rest of the first plan is a feasible plan for the next horizon (but for
    # its last step), so continuing it cannot beat the warm solve by more than the grid's
    # error; and the warm solve matches the cold one within that error.
    cold = solve_dp(model, nxt)
    assert second.objective <= cold.objective + 2e-3 * abs(cold.objective)


def test_warm_start_falls_back_to_the_guide_pass_when_the_state_jumps():
    model, inputs = _irma_night()
    warm = WarmDP(model)
    first = warm(inputs)
    nxt = _next_horizon(model, inputs, first)
    jumped = dataclasses.replace(nxt, e_bat0_wh=nxt.e_bat0_wh + 300.0)  # > half a tube off
    plan = warm(jumped)
    assert plan.info["n_passes"] >= 2
    np.testing.assert_array_equal(plan.u_s, solve_dp(model, jumped).u_s)
    # a fridge far from the prediction: the previous solve was not the last step's
    later = _next_horizon(model, jumped, plan)
    stale = dataclasses.replace(later, t_fr0_c=later.t_fr0_c + 1.0)
    assert warm(stale).info["n_passes"] >= 2


def test_a_warm_solve_worse_than_the_carried_plan_is_repeated_cold(monkeypatch):
    """The carried plan (the previous plan one step on) is the check on a warm solve: a
    warm pass that returns a plan far worse than it (injected here: every compressor run
    dropped) must be replaced by a cold solve of the same horizon."""
    from resilient_hems.control.mpc.dp import solver as dp_module

    model, inputs = _irma_night()
    warm = WarmDP(model)
    first = warm(inputs)
    nxt = _next_horizon(model, inputs, first)
    real = dp_module.solve_dp

    def broken_when_warm(m, inp, grid=DEFAULT_GRID, guide_path=None):
        plan = real(m, inp, grid, guide_path)
        if guide_path is None:
            return plan
        off = np.zeros(m.n)
        gamma, t_fr, e_bat, _ = simulate_model(m, inp, off, plan.u_s)
        return dataclasses.replace(plan, u_fr=off, gamma=gamma, t_fr_c=t_fr, e_bat_wh=e_bat,
                                   objective=objective(m, plan.u_s, gamma, t_fr, e_bat))

    monkeypatch.setattr(dp_module, "solve_dp", broken_when_warm)
    plan = warm(nxt)
    cold = real(model, nxt)
    assert plan.info["warm_rejected"] == 1.0
    assert plan.objective == cold.objective
    np.testing.assert_array_equal(plan.u_fr, cold.u_fr)
    assert plan.info["n_passes"] >= 1 + cold.info["n_passes"]  # both solves are counted


def test_a_binding_tube_is_recentred_and_widened():
    """A guide that keeps the battery level all night: the night's loads pull the plan
    onto the tube's lower edge, which must trigger a guide pass and a re-centred tube."""
    model, inputs = _irma_night()
    flat = np.full(model.n + 1, inputs.e_bat0_wh)
    plan = solve_dp(model, inputs, DPGrid(), guide_path=flat)
    _assert_feasible(model, plan)
    assert plan.info["n_passes"] >= 3  # the flat tube, a guide pass, a tube around it
    assert plan.objective <= solve_dp(model, inputs).objective + 1e-9


# --- refinement of the secondary schedule with the compressor schedule fixed (solver) ---


def _replayed(model: ControllerModel, inputs: HorizonInputs, u_fr: np.ndarray,
              u_s: np.ndarray) -> Plan:
    gamma, t, e, ok = simulate_model(model, inputs, u_fr, u_s)
    assert ok.all()
    return Plan(u_fr=u_fr, u_s=u_s, gamma=gamma, t_fr_c=t, e_bat_wh=e,
                objective=objective(model, u_s, gamma, t, e))


def test_refinement_skips_one_early_load_to_serve_two_later_ones():
    """Knapsack by hand: N = 6, no PV, a fridge that neither warms nor runs (house at the
    fridge's temperature), and a battery 1 Wh above what one 80-Wh load at step 0 or two
    40-Wh loads at steps 2 and 3 draw (load / (eta_inv eta_dc)). Serving step 0 is worth
    N - 0 = 6, steps 2 and 3 are worth 4 + 3 = 7: the refinement must switch to them."""
    model = dataclasses.replace(LOSS_AWARE, n=6)
    loss = model.eta_inverter * model.battery.eta_discharge
    e0 = model.battery.e_lo_wh + 80.0 / loss + 1.0
    sec = np.array([80.0, 0.0, 40.0, 40.0, 0.0, 0.0])
    inputs = HorizonInputs(2.0, e0, np.zeros(6), np.full(6, 2.0), sec)
    u_fr = np.zeros(6)
    start = _replayed(model, inputs, u_fr, np.array([1.0, 0, 0, 0, 0, 0]))
    plan = refine_plan(model, inputs, start)
    assert plan is not None
    np.testing.assert_array_equal(plan.u_s, [0, 0, 1, 1, 0, 0])
    np.testing.assert_array_equal(plan.u_fr, u_fr)
    e = np.array([e0, e0 - 40.0 / loss, e0 - 80.0 / loss, e0 - 80.0 / loss,
                  e0 - 80.0 / loss, e0 - 80.0 / loss])  # E(1)..E(6)
    e = np.concatenate(([e0], e[:-1]))  # E(1) = E(0): nothing drawn at steps 0 and 1
    expected = -model.weights.battery * e.sum() - model.weights.secondary * (4 + 3)
    assert plan.objective == pytest.approx(expected, abs=1e-9)
    assert plan.objective < start.objective - 0.99  # one unit of secondary weight better
    # nothing to gain from the optimum itself
    assert refine_plan(model, inputs, plan) is None


@pytest.mark.parametrize(("seed", "regime"), [(s, r) for s in range(6)
                                              for r in ("tight", "mixed", "sunny")])
def test_refinement_matches_enumeration_with_the_compressor_fixed(seed, regime):
    """From an all-secondary-off start, the refinement reaches the best (u_s, fast) schedule
    that enumeration finds for the same compressor schedule, within the tolerance of the
    DP's brute-force tests. The tube covers the whole battery: the start's battery path can
    be more than the default tube's 300 Wh from the optimum's (seed 205 ends 305 Wh higher),
    which the shipped DP's start never is by much."""
    model, inputs = _case(200 + seed, 7, regime, "loss_aware", "priority")
    u_fr = solve_dp(model, inputs, DPGrid(refine=None)).u_fr
    best = _brute_force(model, inputs, u_fr)
    start = _replayed(model, inputs, u_fr, np.zeros(model.n))
    whole = RefineGrid(half_width_wh=model.battery.e_hi_wh - model.battery.e_lo_wh)
    plan = refine_plan(model, inputs, start, whole) or start
    _assert_feasible(model, plan)
    _assert_consistent(model, inputs, plan)
    np.testing.assert_array_equal(plan.u_fr, u_fr)
    assert plan.objective >= best - 1e-9 * (1 + abs(best))
    assert plan.objective <= best + 1e-3 * abs(best) + 1e-3


def test_refinement_fixes_the_worst_solve_of_the_bench_week():
    """Step 756 of the bundled Irma week at the state the shipped MPC reached there (from
    ``hems bench --json`` at 22ad8c3): HiGHS (mip_rel_gap 1e-4, 20 s) found J = -1368.774
    with a dual bound of -1368.847, by skipping one 51-Wh fan-and-light step at step 90 of
    the horizon to serve two 43-Wh steps at 108 and 109; the two-dimensional DP alone is
    1.2 % worse. With the refinement the shipped DP is within 0.01 % of HiGHS's J."""
    from resilient_hems.exogenous import build_exogenous

    cfg = ScenarioConfig().updated(simulation={"days": 7.0})
    exo = build_exogenous(cfg)
    model = controller_model(cfg)
    k, n = 756, model.n
    inputs = HorizonInputs(0.6509957004338351, 1238.8850386473664, exo.pv_wh[k:k + n],
                           exo.t_house_c[k:k + n], exo.secondary_wh[k:k + n])
    highs_j, highs_bound = -1368.7741365645256, -1368.8468546871106
    unrefined = solve_dp(model, inputs, DPGrid(refine=None))
    plan = solve_dp(model, inputs)
    _assert_feasible(model, plan)
    _assert_consistent(model, inputs, plan)
    assert unrefined.objective > highs_j + 1e-2 * abs(highs_j)  # the case is still hard
    assert plan.info["refined"] == 1.0
    assert highs_bound - 1e-9 <= plan.objective <= highs_j + 1e-4 * abs(highs_j)


def test_refine_grid_validation():
    with pytest.raises(ValueError, match="e_step_wh"):
        RefineGrid(e_step_wh=0.0)
    with pytest.raises(ValueError, match="half_width_wh"):
        RefineGrid(half_width_wh=-5.0)


def test_interpolation_at_a_windows_last_node_is_that_nodes_value():
    """A successor that lands exactly on the last node (a charge clipped at e_hi) must read
    that node even when its neighbour is infeasible: a + 1 * (b - a) with a = 1e30 cancels
    to 0 in floating point."""
    from resilient_hems.control.mpc.dp.grid import interp as interp_2d
    from resilient_hems.control.mpc.dp.grid import interp_1d

    assert interp_1d(np.array([1e30, -5000.0]), 1.0) == -5000.0
    v = np.array([[1e30, -5.0], [1e30, -7.0]])
    assert interp_2d(v, (0, 1.0), 1.0) == -7.0
    assert interp_2d(v, (0, 0.0), 1.0) == -5.0
