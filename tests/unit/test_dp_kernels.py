"""The compiled kernels of the DP (``dp.kernels``) against what they replace: the numpy
passes (``dp.passes``: the 2-D DP's and the refinement's) bit for bit, the models' one-step
functions exactly, a scalar loop for the vectorised action table; and the grid's bound on
memory for a battery far larger than the paper's."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import tracemalloc

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_dp import _problems

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.mpc.dp import (
    DPGrid,
    RefineGrid,
    WarmDP,
    refine_plan,
    solve_dp,
    warm_up_kernels,
)
from resilient_hems.control.mpc.dp import kernels as kern
from resilient_hems.control.mpc.dp.grid import TOL_E, TOL_G, ActionTable, action_table, model_params
from resilient_hems.control.mpc.dp.passes import simulate_compiled, stages
from resilient_hems.control.mpc.problem import (
    ControllerModel,
    HorizonInputs,
    controller_model,
    simulate_model,
)
from resilient_hems.models.battery import bus_step_wh
from resilient_hems.models.fridge import next_temperature_c

MODEL = controller_model(ScenarioConfig())
PLAN_FIELDS = ("u_fr", "u_s", "gamma", "t_fr_c", "e_bat_wh")


def _assert_same(a, b) -> None:
    for name in PLAN_FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.objective == b.objective and a.status == b.status
    assert a.info == b.info


@pytest.mark.parametrize("paper", [False, True])
def test_kernel_steps_are_the_models_steps(paper: bool) -> None:
    """The kernels' battery and fridge steps equal bus_step_wh and next_temperature_c
    exactly, at random states, flows (surplus and deficit, near e_hi) and caps."""
    cfg = ScenarioConfig().updated(controller={"controller_model": "paper"}) if paper else None
    model = MODEL if cfg is None else controller_model(cfg)
    b, par = model.battery, model_params(model)
    rng = np.random.default_rng(7)
    for _ in range(2000):
        e = float(rng.uniform(b.e_lo_wh, b.e_hi_wh))
        if rng.random() < 0.3:
            e = b.e_hi_wh - float(rng.uniform(0.0, 50.0))
        net, cap = float(rng.uniform(-400.0, 400.0)), float(rng.uniform(50.0, 300.0))
        e_next, _, short = kern.successor(e, net, cap, 0.0, 0, 0, model.n, par)
        assert e_next == bus_step_wh(e, net, cap, b)[0]
        assert short == max(b.e_lo_wh - TOL_E - e_next, 0.0) if net < 0 else short == 0.0
        t, th, u = float(rng.uniform(-5, 15)), float(rng.uniform(15, 40)), int(rng.integers(2))
        assert kern.next_temperature(t, u, th, par) == next_temperature_c(t, u, th, model.fridge)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_problems(), st.data())
def test_compiled_rollout_is_simulate_model(problem, data) -> None:
    """simulate_compiled replays any decisions (including infeasible ones: overdrawn battery,
    a frozen fridge, fast charging) exactly as simulate_model does."""
    model, inputs = problem
    n = model.n
    bits = st.lists(st.sampled_from([0.0, 1.0]), min_size=n, max_size=n)
    u_fr, u_s = np.array(data.draw(bits)), np.array(data.draw(bits))
    fast = np.array(data.draw(bits)) > 0.5
    expected = simulate_model(model, inputs, u_fr, u_s, fast)
    for name, got, want in zip(("gamma", "t_fr", "e_bat", "ok"),
                               simulate_compiled(model, inputs, u_fr, u_s, fast), expected,
                               strict=True):
        np.testing.assert_array_equal(got, want, err_msg=name)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_problems())
def test_reachable_rows_are_the_same_compiled_or_not(problem) -> None:
    model, inputs = problem
    has_u = action_table(model, inputs).has_u()
    fast, slow = (stages(model, inputs, DPGrid(kernel=k), has_u) for k in ("numba", "numpy"))
    np.testing.assert_array_equal(fast.rows, slow.rows)


def test_the_numpy_passes_run_without_numba() -> None:
    """numba and its runtime (about 120 MB) are imported only by the compiled passes: an
    MPC day on the numpy passes (variant mpc_numpy) never loads them."""
    code = (
        "import sys\n"
        "from resilient_hems.config import ScenarioConfig\n"
        "from resilient_hems.studies.scenario import resolve_scenario, run_scenario\n"
        "cfg = ScenarioConfig().updated(simulation={'days': 0.25})\n"
        "r = run_scenario(resolve_scenario(cfg, 'mpc_numpy'))\n"
        "assert r.metrics['steps'] == 36, r.metrics['steps']\n"
        "print('numba' in sys.modules, 'llvmlite' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split() == ["False", "False"], out.stderr


def _scalar_actions(model: ControllerModel, inputs: HorizonInputs) -> list[list[tuple]]:
    """The action list as a scalar loop over steps and slots (the code before the table)."""
    w, n, unit, b = model.weights, model.n, model.battery.charge_limit_wh, model.battery
    normal, fast_cap = min(1.0, model.gamma_max) * unit, model.gamma_max * unit
    out = []
    for k in range(n):
        pv, sec = float(inputs.pv_wh[k]), float(inputs.secondary_wh[k])
        acts = []
        for u_fr in (0, 1):
            for u_s in (0, 1) if sec > 0 else (0,):
                net = pv - (u_fr * model.fridge.energy_on_wh + u_s * sec) / model.eta_inverter
                if net < 0:
                    gamma = net / unit
                    if gamma < model.gamma_min - TOL_G or -net > b.discharge_limit_wh + TOL_E:
                        continue
                    modes = [(False, normal, net / b.eta_discharge, gamma)]
                else:
                    c = min(net, normal)
                    modes = [(False, normal, b.eta_charge * c, c / unit)]
                    if net > normal and fast_cap > normal:
                        c = min(net, fast_cap)
                        modes.append((True, fast_cap, b.eta_charge * c, c / unit))
                for fast, cap, delta, gamma in modes:
                    cost = (w.gamma * gamma + w.fast * max(gamma - 1.0, 0.0)
                            - w.secondary * (n - k) * u_s)
                    acts.append((u_fr, u_s, fast, net, cap, delta, cost))
        out.append(acts)
    return out


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_problems())
def test_action_table_is_the_scalar_loop(problem) -> None:
    model, inputs = problem
    table = action_table(model, inputs)
    assert [[tuple(a) for a in stage] for stage in table.lists()] == _scalar_actions(
        model, inputs)
    assert isinstance(table, ActionTable) and table.start[-1] == len(table.u_fr)


GRIDS = [DPGrid(), DPGrid(0.2, 40.0, guide=None), DPGrid(dtype="float64"),
         DPGrid(tube_half_width_wh=15.0), DPGrid(refine=RefineGrid(0.5, 100.0))]


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_problems(), st.sampled_from(GRIDS))
def test_compiled_passes_equal_the_numpy_passes(problem, grid) -> None:
    """Plans, exact J, value estimates and pass counts bit for bit."""
    model, inputs = problem
    _assert_same(solve_dp(model, inputs, grid),
                 solve_dp(model, inputs, dataclasses.replace(grid, kernel="numpy")))


def _irma(k: int, t0: float, e0: float, model: ControllerModel = MODEL) -> HorizonInputs:
    from resilient_hems.exogenous import build_exogenous

    exo = build_exogenous(ScenarioConfig().updated(simulation={"days": 7.0}))
    n = model.n
    return HorizonInputs(t0, e0, exo.pv_wh[k:k + n], exo.t_house_c[k:k + n],
                         exo.secondary_wh[k:k + n])


def test_compiled_warm_loop_equals_numpy_on_the_irma_week() -> None:
    """A warm-started chain of solves (each from the state its plan predicts) and the
    worst solve of the bench week, refined, are the same with either kernel."""
    fast, slow = WarmDP(MODEL), WarmDP(MODEL, DPGrid(kernel="numpy"))
    inp = _irma(126, 1.55, 2097.4)
    for step in range(126, 132):
        a, b = fast(inp), slow(inp)
        _assert_same(a, b)
        inp = dataclasses.replace(_irma(step + 1, float(a.t_fr_c[0]), float(a.e_bat_wh[0])))
    worst = _irma(756, 0.6509957004338351, 1238.8850386473664)
    start = solve_dp(MODEL, worst, DPGrid(refine=None))
    a, b = refine_plan(MODEL, worst, start), refine_plan(MODEL, worst, start, kernel="numpy")
    assert a is not None and b is not None
    _assert_same(dataclasses.replace(a, info={}), dataclasses.replace(b, info={}))


def test_a_very_large_battery_keeps_the_grid_bounded() -> None:
    """100 MWh (18,500 times the paper's usable range): the guide pass coarsens to at most
    max_e_cells cells (and says so), the tube keeps its +-200 Wh at 1.25 Wh, so the memory
    of a solve stays that of the paper's battery."""
    b = MODEL.battery
    big = dataclasses.replace(MODEL, battery=dataclasses.replace(b, e_hi_wh=1e8))
    warm_up_kernels(big)
    inp = _irma(126, 1.55, 5e7, big)
    tracemalloc.start()
    plan = solve_dp(big, inp)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert plan.status == "optimal"
    grid = DPGrid()
    assert plan.info["full_e_step_wh"] == pytest.approx((1e8 - b.e_lo_wh) / grid.max_e_cells)
    assert plan.info["n_e"] <= 2 * 4 * grid.tube_half_width_wh / grid.e_step_wh + 3
    assert peak < 100e6, f"{peak / 1e6:.0f} MB"

