"""The DP's grid made finer for a convergence study (``DPGrid.finer``, ``[controller]
dp_grid_scale``): the default builds exactly the shipped solver, a finer grid plans no worse
than the shipped one on horizons checked by enumeration and on a night of the Irma week, and
the configuration refuses what is not a scale (issue 21, "Knife-edge nights")."""

from __future__ import annotations

import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.factory import cold_solve, resolve
from resilient_hems.control.mpc.dp import DEFAULT_GRID, DPGrid, RefineGrid, solve_dp
from resilient_hems.control.mpc.problem import controller_model

sys.path.insert(0, str(Path(__file__).parent))
from test_dp import _brute_force, _case, _irma_night


def test_scale_one_is_the_shipped_grid_itself():
    assert DEFAULT_GRID.finer(1) is DEFAULT_GRID
    assert DPGrid(kernel="numpy").finer(1) == DPGrid(kernel="numpy")


def test_a_finer_grid_divides_every_spacing_and_keeps_every_width():
    g = DEFAULT_GRID.finer(4)
    assert (g.t_step_c, g.e_step_wh, g.t_coarse_step_c) == (0.025, 0.3125, 1.0)
    assert g.guide == (0.05, 5.0)
    assert g.refine == RefineGrid(e_step_wh=0.0625, half_width_wh=300.0)
    assert g.max_e_cells == 4 * DEFAULT_GRID.max_e_cells
    assert (g.tube_half_width_wh, g.t_fine_margin_c) == (200.0, 0.5)
    assert (g.dtype, g.kernel) == (DEFAULT_GRID.dtype, DEFAULT_GRID.kernel)
    # the guide pass really is 4x finer on system A's 4320 Wh: 864 cells, within the budget
    assert 4320 / g.guide[1] <= g.max_e_cells
    none = DPGrid(guide=None, refine=None).finer(2)
    assert none.guide is None and none.refine is None and none.e_step_wh == 0.625


@pytest.mark.parametrize("bad", [0, -1, 1.5, 2.0, True, "2"])
def test_finer_refuses_what_is_not_a_whole_scale(bad):
    with pytest.raises(ValueError, match="scale"):
        DEFAULT_GRID.finer(bad)


def test_the_configuration_defaults_build_the_shipped_solver():
    cfg = ScenarioConfig()
    assert cfg.controller.dp_grid_scale == 1
    solve = cold_solve(resolve(cfg, "mpc"))
    assert asdict(solve.keywords["grid"]) == asdict(DEFAULT_GRID)
    assert solve.args[0] == controller_model(cfg)


def test_the_configuration_scale_reaches_the_solver():
    cfg = ScenarioConfig().updated(controller={"dp_grid_scale": 2})
    solve = cold_solve(resolve(cfg, "mpc"))
    assert solve.keywords["grid"] == DPGrid().finer(2)
    assert solve.args[0] == controller_model(cfg)
    numpy = cold_solve(resolve(cfg.updated(controller={"solver": "dp_numpy"}), "mpc"))
    assert numpy.keywords["grid"] == DPGrid(kernel="numpy").finer(2)


@pytest.mark.parametrize("fields", [{"dp_grid_scale": 0}, {"dp_grid_scale": 9},
                                    {"dp_grid_scale": 1.5}, {"dp_grid_scale": 2.0},
                                    {"dp_grid_scale": True}, {"dp_grid_scale": "2"}])
def test_the_configuration_refuses_bad_scales(fields):
    with pytest.raises(ValueError):  # pydantic's ValidationError (load_config: ConfigError)
        ScenarioConfig().updated(controller=fields)


@pytest.mark.parametrize("seed", [36, 15, 1, 2, 13, 14])
def test_a_finer_grid_matches_enumeration_on_tight_horizons(seed):
    """Six steps, a nearly empty battery and a warm fridge (``test_dp``'s tight cases):
    the shipped grid and the grid 2x and 4x finer all find the best J of every decision
    sequence, scored by the model."""
    model, inputs = _case(seed, 6, "tight", "loss_aware", "priority")
    best = _brute_force(model, inputs)
    for scale in (1, 2, 4):
        plan = solve_dp(model, inputs, DEFAULT_GRID.finer(scale))
        assert plan.status == "optimal"
        assert best - 1e-9 * (1 + abs(best)) <= plan.objective <= best + 1e-9 * (1 + abs(best))


def test_a_finer_grid_is_no_worse_on_an_irma_night_and_its_value_converges():
    """The Irma week's step 126 (a night the battery cannot carry every fan and light
    through): the finer plans' exact J is no worse than the shipped plan's, and the grid's
    own estimate of the value at the measured state moves towards the plan's exact J."""
    model, inputs = _irma_night()
    plans = {s: solve_dp(model, inputs, DEFAULT_GRID.finer(s)) for s in (1, 2, 4)}
    for p in plans.values():
        assert p.status == "optimal"
    tol = 1e-9 * abs(plans[1].objective)
    assert plans[2].objective <= plans[1].objective + tol
    assert plans[4].objective <= plans[2].objective + tol
    err = {s: abs(p.info["value_estimate"] - p.objective) for s, p in plans.items()}
    assert err[4] < err[2] < err[1]
    assert plans[4].info["full_e_step_wh"] == pytest.approx(5.0)
    assert np.isfinite(plans[4].objective)
