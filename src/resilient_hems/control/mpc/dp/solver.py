"""The MPC problem solved by dynamic programming on a (fridge temperature, battery energy) grid.

Same decisions and objective as the MILP (see ``problem``): at each step k the actions are
``u_fr`` in {0, 1}, ``u_s`` in {0, 1} (0 where there is no secondary demand) and a charge
mode in {normal, fast} (only distinct when the PV surplus exceeds the normal cap). Given an
action the battery flow follows ``simulate_model``: a surplus charges the battery up to the
mode's cap and never past ``e_hi``, a deficit is drawn from the battery. Storing usable PV
rather than spilling it is never worse when ``gamma_w <= battery_w * eta_charge * E_c``: a
stored Wh costs ``gamma_w / E_c`` and is worth at least ``battery_w * eta_charge`` in the
next state (and never less later, since energy in the battery only widens the choices);
``solve_dp`` checks this condition.

Stage cost of an action at step k that lands in (T', E')::

    zeta_w (N-k) max(T' - t_hi, 0) - battery_w E' + gamma_w Gamma
        + fast_w max(Gamma - 1, 0) - secondary_w (N-k) u_s

with T' < t_lo, E' < e_lo, Gamma < gamma_min or a discharge above the cap infeasible, and
terminal value 0. Summed over the horizon this is exactly ``objective``.

Method
------
One pass is backward value iteration over a grid with bilinear interpolation of V_{k+1},
then a forward pass from the measured (continuous) state that picks, at each step, the
action minimising stage cost + interpolated V_{k+1} at the *exact* successor; the plan is
then rolled out by ``simulate_model``, so its trajectory is the model's, not the grid's.

A solve takes two passes (``DPGrid.guide``):

1. a guide pass on a coarse grid (0.2 degC x 20 Wh) over the whole battery range;
2. a pass on the fine grid (0.1 degC x 1.25 Wh) restricted, stage by stage, to a tube of
   +- 200 Wh around the guide plan's battery trajectory. Cells outside the tube count as
   infeasible, so the pass returns a plan that is feasible for the model and optimal for
   the fine grid among plans that stay in the tube. If the plan runs along an edge of the
   tube that is not a battery limit, the tube may have hidden a better plan: the pass is
   repeated around that plan with a tube twice as wide (three tube passes at most; a
   warm-started solve, below, first retries with a guide pass).

The better of the plans (by their exact J) is then refined (``DPGrid.refine``, below,
"Refinement"): with its compressor schedule fixed, its secondary schedule and charge modes
are re-solved by a one-dimensional DP on a 0.25 Wh battery grid, which resolves the
"one more run" cliffs that the temperature interpolation smears (about 3 ms; the refined
plan is kept only if its exact J is lower). In a closed loop, :class:`WarmDP` centres the
tube on the previous plan instead (one step on, offset to the measured energy), which
saves the guide pass.

What the grid stores at stage k (k >= 1) is

    S_k(T, E) = V_k(T, E) - battery_w E + zeta_w (N-k+1) max(T - t_hi, 0) - O_k,

i.e. the value plus the two stage-cost terms that depend only on the landing state, so the
cost of an action is a scalar (except where a charge is clipped at ``e_hi``), and minus a
per-stage constant O_k (the secondary rewards still to come) that keeps the numbers small
near good trajectories, so float32 resolves the tiny battery weights. Both added terms are
interpolated exactly: -battery_w E is linear in E, and the slack is linear between T nodes
because t_hi is a node.

Accuracy: the plan is scored exactly, and it is optimal except where interpolating V_{k+1}
between nodes misranks two actions. That error is small where V is piecewise linear between
nodes, but V jumps where the battery can just afford one more load run (or the fridge can
just be cooled without freezing), and states within a cell of such a cliff are mispriced.
Those cliffs sit at every energy level from which the rest of the night's loads can just be
carried, not only near e_lo, so the error shrinks only about linearly with the E spacing:
this is why the second pass is fine in E (1.25 Wh) and narrow (a tube) rather than fine
everywhere. Where the cliff's energy depends on the fridge temperature, interpolating
between two rows smears it over much more than an E cell; the refinement removes that part
for the secondary schedule, not for the compressor's (a plan that should shift a compressor
run to afford a fan-and-light step keeps that error). ``hems bench`` measures what is left
against HiGHS and a grid 4x finer.

Speed (a 144-step solve takes a few milliseconds warm-started, refinement included, on
one core: ``hems bench`` measures it; the same passes in plain numpy, ``DPGrid.kernel =
"numpy"``, take about 25 ms):

* The passes run as compiled loops (``kernels``: in C, ``_ckernels.c``, an extension
  module built with the package, else numba's JIT of ``kernels`` cached on disk) that
  compute the same numbers in the same order as the numpy passes (``passes``); the
  structure below is what makes either fast.
* The T successor ``a T + b_on u_fr + d T_house(k)`` is an affine map of the grid, so the
  interpolation along T is a row gather of S and of its row differences per (k, u_fr),
  shared by all actions with that ``u_fr``.
* The E successor is ``E + delta`` with the same delta for every grid cell (clipped at
  ``e_hi`` when charging), so the interpolation along E is a constant fractional shift of
  the stage's columns: two slices per action, no gathers. Each stage holds its own window
  of columns of one global E grid, so a window's offset only adds a whole number of cells
  to the shift; successors outside the next window (below ``e_lo`` or outside the tube)
  are left infeasible, and clipped charges are handled by the e_hi rule.
* Rows are restricted per stage to the temperatures reachable from the measured T0 (the
  hull of the successors of the lowest row under cooling and the highest row idle).

Grid (``DPGrid``)
-----------------
E: uniform on [e_lo, e_hi], step ``e_step_wh`` (shrunk so that it divides the range);
a pass stores only its windows of it (``grid``), and a full-range pass has at most
``max_e_cells`` cells (its spacing widened for a large battery).
T: ``t_step_c`` on [t_lo, t_hi + t_fine_margin_c] (with t_hi a node) and ``t_coarse_step_c``
above, up to the first node >= max(T0, max T_house). Since a + d = 1 and b_on <= 0, T' is a
convex combination of T and T_house minus cooling, so T' <= max(T, max T_house): no
successor of a grid state lies above the grid and nothing is clamped at the top. Far above
the band the fridge is cooled whenever it can be (the slack term dominates every other
term) and V is close to linear in T there, so a coarse spacing loses little; set
``t_coarse_step_c = t_step_c`` for a uniform grid. Below t_lo nothing is feasible.

Refinement
----------
Why: the two-dimensional DP interpolates its value function in the fridge
temperature as well as in the battery energy, and where the energy at which the battery can
just carry one more secondary step through the night depends on the temperature, that cliff
is smeared over a whole temperature cell: the plan may then serve one step early in the
horizon where the optimum skips it to serve two later ones (the worst solve of the bench
week, 1.2 % above the best J, was of this kind). With the compressor schedule fixed the
fridge trajectory, its slack and its energy are fixed too, so what is left is a
one-dimensional problem in E that a fine grid (0.25 Wh) solves in a few milliseconds,
cliffs included to within a grid cell.

Method: backward value iteration over per-stage windows of E (a tube around the plan's
battery path, the same windows as the DP's tube pass) with linear interpolation, using the
DP's actions that share the plan's compressor decision; a charge clipped at ``e_hi`` lands
on ``e_hi`` with its Gamma recomputed. Then a forward pass from the measured energy picks,
at each step, the action minimising stage cost + interpolated value at the exact successor,
and the result is replayed by ``simulate_model``. The refined plan replaces the DP's only
if it is feasible and its exact J is lower, so refinement never makes a plan worse.

Modules of the package, each importing only those before it: ``grid`` (settings, actions,
windows, interpolation: what every pass shares), ``kernels`` (the passes as numba loops,
and their C copy ``_ckernels.c``), ``passes`` (the passes in numpy
and in the kernels); this one runs a solve.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from resilient_hems.control.mpc.dp.grid import (
    DEFAULT_GRID,
    DEFAULT_REFINE,
    Action,
    ActionTable,
    DPGrid,
    EWindows,
    Kernel,
    RefineGrid,
    action_table,
    check,
    full_windows,
    interp,
    locate_t,
    model_params,
    tube_windows,
)
from resilient_hems.control.mpc.dp.passes import (
    Stages,
    replay,
    simulate_compiled,
    stages,
    sweep_1d_compiled,
    sweep_1d_numpy,
    sweep_2d_compiled,
    sweep_2d_numpy,
)
from resilient_hems.control.mpc.problem import (
    ControllerModel,
    HorizonInputs,
    Plan,
    objective,
)
from resilient_hems.messages import SolveStatus


@dataclass
class _Problem:
    """One solve's data shared by its passes: the actions, as arrays (for the kernels) and,
    for the numpy passes, as lists."""

    model: ControllerModel
    inputs: HorizonInputs
    table: ActionTable
    has_u: np.ndarray  # (N, 2): whether stage k has an action with u_fr = 0, 1
    acts: list[list[Action]] | None
    par: np.ndarray


def _problem(model: ControllerModel, inputs: HorizonInputs, kernel: Kernel) -> _Problem:
    check(model, inputs)
    table = action_table(model, inputs)  # the same for every pass: not grid-dependent
    return _Problem(model, inputs, table, table.has_u(),
                    table.lists() if kernel == "numpy" else None, model_params(model))


@dataclass
class _Pass:
    plan: Plan
    value_estimate: float
    n_states: int
    n_rows: int
    n_cols: int


def _run_pass(pb: _Problem, st: Stages, ew: EWindows, kernel: Kernel) -> _Pass:
    model, inputs = st.model, st.inputs
    if kernel == "numpy":
        assert pb.acts is not None
        u_fr, u_s, fast, feasible, stage0, n_states = sweep_2d_numpy(st, ew, pb.acts)
    else:
        u_fr, u_s, fast, feasible, stage0, n_states = sweep_2d_compiled(st, ew, pb.table,
                                                                        pb.par)
    gamma, t_fr, e_bat, ok = replay(kernel)(model, inputs, u_fr, u_s, fast)
    r0, r1 = st.rows[0]
    t0, e0 = float(inputs.t_fr0_c), float(inputs.e_bat0_wh)
    v0 = interp(stage0, locate_t(st.tg.tolist(), t0, r0, r1),
                (e0 - model.battery.e_lo_wh) / ew.step_wh - ew.lo[0])
    v0 += model.weights.battery * e0 + float(sum(st.offsets))
    plan = Plan(
        u_fr=u_fr, u_s=u_s, gamma=gamma, t_fr_c=t_fr, e_bat_wh=e_bat,
        objective=objective(model, u_s, gamma, t_fr, e_bat),
        status=SolveStatus.OPTIMAL if feasible and bool(ok.all()) else SolveStatus.INFEASIBLE,
        gap=0.0,
    )
    return _Pass(plan, v0, n_states, *stage0.shape)


def _rank_plan(plan: Plan) -> tuple[bool, float]:
    return (plan.status is not SolveStatus.OPTIMAL, plan.objective)


def _rank(p: _Pass) -> tuple[bool, float]:
    return _rank_plan(p.plan)


def solve_dp(model: ControllerModel, inputs: HorizonInputs, grid: DPGrid = DEFAULT_GRID,
             guide_path: np.ndarray | None = None) -> Plan:
    """Minimise the MPC objective by dynamic programming (see the module docstring).

    ``guide_path`` (battery energy at stages 0..N) centres the tube instead of a guide pass
    (see :class:`WarmDP`); it is ignored when ``grid.guide`` is None.

    Returns a Plan rolled out by ``simulate_model`` from the chosen decisions, with
    ``objective`` its exact J and ``info`` = {"value_estimate": V_0(T0, E0) from the grid
    of the pass that made the plan, "n_states": grid cells evaluated over all passes,
    "n_t", "n_e": rows and columns of the chosen pass at stage 0, "from_guide": 1 if the
    guide pass's plan was the best one, "n_passes": passes run, "refined": 1 if the
    refinement (``grid.refine``) improved the plan, "refine_gain": the decrease in J it
    brought, "full_e_step_wh": the E spacing a full-range pass used (wider than asked for
    when the battery needs more than ``grid.max_e_cells`` cells; 0 if none ran)}.
    ``status`` is "optimal", or "infeasible" if at some step no action respects the hard
    limits (the plan then takes the least violating action there).
    """
    t_start = time.perf_counter()
    pb = _problem(model, inputs, grid.kernel)
    st = stages(model, inputs, grid, pb.has_u)
    full_step = 0.0
    if grid.guide is None:
        windows = full_windows(model, grid.e_step_wh, grid.max_e_cells)
        best = _run_pass(pb, st, windows, grid.kernel)
        n_states, from_guide, n_passes, full_step = best.n_states, False, 1, windows.step_wh
    else:
        # a tube that binds (the plan runs along its edge) may hide a better plan: re-centre
        # it on a guide pass (if it followed a warm start), then on the plan, twice as wide
        passes: list[tuple[bool, _Pass]] = []  # (is the guide pass, pass)
        path, half, warm = guide_path, grid.tube_half_width_wh, guide_path is not None
        for _ in range(3):
            if path is None:
                guide, full_step = _guide_pass(pb, grid)
                passes.append((True, guide))
                path = _battery_path(inputs, guide.plan)
            windows = tube_windows(model, grid.e_step_wh, half, path)
            tube = _run_pass(pb, st, windows, grid.kernel)
            passes.append((False, tube))
            tube_path = _battery_path(inputs, tube.plan)
            if not _binds(model, windows, tube_path):
                break
            if warm:
                path, warm = None, False
            else:
                path, half = tube_path, 2.0 * half
        from_guide, best = min(passes, key=lambda gp: _rank(gp[1]))
        n_states = sum(p.n_states for _, p in passes)
        n_passes = len(passes)
    plan = best.plan
    refined = None if grid.refine is None else _refine(pb, plan, grid.refine, grid.kernel)
    if refined is not None:
        plan = refined
    plan.solve_time_s = time.perf_counter() - t_start
    plan.info = {"value_estimate": best.value_estimate, "n_states": float(n_states),
                 "n_t": float(best.n_rows), "n_e": float(best.n_cols),
                 "from_guide": float(from_guide), "n_passes": float(n_passes),
                 "refined": float(refined is not None),
                 "refine_gain": best.plan.objective - plan.objective,
                 "full_e_step_wh": full_step}
    return plan


def _refine(pb: _Problem, plan: Plan, refine: RefineGrid, kernel: Kernel) -> Plan | None:
    if plan.status is not SolveStatus.OPTIMAL:
        return None
    windows = tube_windows(pb.model, refine.e_step_wh, refine.half_width_wh,
                           _battery_path(pb.inputs, plan))
    return _refine_secondary(pb.model, pb.inputs, plan, pb.table, windows.lo, windows.hi,
                            windows.step_wh, windows.cells, kernel)


def refine_plan(model: ControllerModel, inputs: HorizonInputs, plan: Plan,
                refine: RefineGrid = DEFAULT_REFINE, kernel: Kernel = "numba") -> Plan | None:
    """``plan`` with its secondary schedule and charge modes re-solved on ``refine``'s
    battery grid and its compressor schedule kept ("Refinement" above); None if that is not
    strictly better in exact J or ``plan`` is not feasible."""
    if plan.status is not SolveStatus.OPTIMAL:
        return None
    return _refine(_problem(model, inputs, kernel), plan, refine, kernel)


def _refine_secondary(model: ControllerModel, inputs: HorizonInputs, plan: Plan,
                     table: ActionTable, lo: np.ndarray, hi: np.ndarray, step_wh: float,
                     cells: int, kernel: str = "numba") -> Plan | None:
    """The best plan with ``plan``'s compressor schedule on the given E windows (stage k
    holds global columns lo[k]..hi[k] of the grid e_lo + step_wh * c, c = 0..cells), or
    None if it is not strictly better than ``plan`` in exact J; ``table`` holds the DP's
    actions of every stage."""
    n = model.n
    u_fr = np.asarray(plan.u_fr).round().astype(np.int64)
    if kernel == "numpy":
        acts = [[a for a in table.stage(k) if a.u_fr == u_fr[k]] for k in range(n)]
        if any(not stage for stage in acts):
            return None
        u_s, fast = sweep_1d_numpy(model, inputs, acts, lo, hi, step_wh, cells)
    else:
        u_s, fast = sweep_1d_compiled(model, inputs, table, lo, hi, step_wh, cells, u_fr)
    if u_s is None:
        return None
    gamma, t_fr, e_bat, ok = replay(kernel)(model, inputs, plan.u_fr, u_s, fast)
    if not ok.all():
        return None
    value = objective(model, u_s, gamma, t_fr, e_bat)
    if not value < plan.objective - 1e-9 * max(1.0, abs(plan.objective)):
        return None
    return Plan(u_fr=np.asarray(plan.u_fr, dtype=float).copy(), u_s=u_s, gamma=gamma,
                t_fr_c=t_fr, e_bat_wh=e_bat, objective=value, status=SolveStatus.OPTIMAL)


def _guide_pass(pb: _Problem, grid: DPGrid) -> tuple[_Pass, float]:
    """The guide pass and the E spacing it used."""
    assert grid.guide is not None
    g_t, g_e = grid.guide
    coarse = replace(grid, t_step_c=g_t, t_coarse_step_c=max(g_t, grid.t_coarse_step_c))
    windows = full_windows(pb.model, g_e, grid.max_e_cells)
    st = stages(pb.model, pb.inputs, coarse, pb.has_u)
    return _run_pass(pb, st, windows, grid.kernel), windows.step_wh


def _battery_path(inputs: HorizonInputs, plan: Plan) -> np.ndarray:
    """E at stages 0..N: the measured energy, then the plan's."""
    return np.concatenate(([float(inputs.e_bat0_wh)], plan.e_bat_wh))


def _binds(model: ControllerModel, windows: EWindows, path: np.ndarray) -> bool:
    """Whether the path comes within two cells of a tube edge that is not a battery limit."""
    x = (path - model.battery.e_lo_wh) / windows.step_wh
    lo, hi = windows.lo, windows.hi
    low = (lo > 0) & (x < lo + 2.0)
    high = (hi < windows.cells) & (x > hi - 2.0)
    return bool(np.any((low | high)[1:]))


def warm_up_kernels(model: ControllerModel, dtype: str = "float32") -> float:
    """Load the kernels (``passes.compiled``: the C extension built with the package; else
    numba's JIT, compiling or loading from its cache) and run each once for ``dtype``
    values on a 3-step horizon of ``model``'s house; returns the seconds it took (about
    0.001 s in C, 0.3 s from the JIT's cache, a few seconds when the JIT compiles). Done
    before a closed loop starts, so that no solve pays it against the deadline; a second
    call in the same process costs nothing."""
    t0 = time.perf_counter()
    if dtype in _WARM:
        return 0.0
    m = replace(model, n=3)
    b = m.battery
    inp = HorizonInputs(0.5 * (m.t_lo_c + m.t_hi_c), 0.5 * (b.e_lo_wh + b.e_hi_wh),
                        np.array([0.0, 3.0 * b.charge_limit_wh, 0.0]), np.full(3, 25.0),
                        np.array([10.0, 0.0, 10.0]))
    grid = replace(DEFAULT_GRID, dtype=dtype, guide=None)  # type: ignore[arg-type]
    pb = _problem(m, inp, "numba")
    windows = full_windows(m, grid.e_step_wh, grid.max_e_cells)
    sweep_2d_compiled(stages(m, inp, grid, pb.has_u), windows, pb.table, pb.par)
    sweep_1d_compiled(m, inp, pb.table, windows.lo, windows.hi, windows.step_wh, windows.cells)
    simulate_compiled(m, inp, np.ones(3), np.ones(3))
    _WARM.add(dtype)
    return time.perf_counter() - t0


_WARM: set[str] = set()


class WarmDP:
    """``solve_dp`` for a closed loop: each solve centres its tube on the previous plan
    carried one step on instead of running the guide pass (which costs about a third of a
    solve). The carried plan is the previous plan's decisions from its second step, idle
    in its new last step, rolled out by ``simulate_model`` from the measured state, so its
    battery path is a whole, feasible one up to the horizon's end. The guide pass still
    runs for the first solve, after a solve without an optimal plan, when the carried plan
    is not feasible, and when the measured state is not what the previous plan predicted
    for this step (energy more than half a tube away, or the fridge more than
    ``max_t_offset_c`` away: the previous solve was not the last step's, e.g. while the
    supervisor held the safe default).

    The carried plan is also a check. By Bellman's argument it is nearly optimal when the
    previous plan was, so a warm solve whose exact J is worse than the carried plan's by
    more than ``carried_tol_rel`` of |J| (and at least ``carried_tol_abs``) is not
    trusted: the solve is repeated cold (guide pass first) and the better plan kept (info
    "warm_rejected" = 1). The pass can misprice states near a tube edge that is not a
    battery limit: a cell next to an infeasible one is interpolated with it, so the region
    that looks feasible shrinks by up to a cell per stage back from such an edge. When the
    tube's last stage repeated the previous plan's last energy (before the carried
    roll-out, commit 98e805d), the morning's charge put good end states near that edge,
    and on a large system plans looked "optimal" with the fridge at 20 degC
    (``benchmarks/warm_start_defect.py``). In the Irma week no solve repeats on sizes A,
    E or F (``tests/regression/test_warm_start_large_system.py``).
    ``cold`` solves without the warm start (for horizons that do not follow each other)."""

    max_t_offset_c = 0.5
    carried_tol_rel = 0.01
    carried_tol_abs = 1.0  # one step's secondary at the horizon's end

    def __init__(self, model: ControllerModel, grid: DPGrid = DEFAULT_GRID):
        self.model, self.grid = model, grid
        self._last: Plan | None = None
        if grid.kernel == "numba":
            warm_up_kernels(model, grid.dtype)

    def __call__(self, inputs: HorizonInputs) -> Plan:
        carried = self._carried(inputs)
        guide = None if carried is None else _battery_path(inputs, carried)
        plan = solve_dp(self.model, inputs, self.grid, guide)
        rejected = carried is not None and (
            plan.status is not SolveStatus.OPTIMAL or plan.objective > carried.objective + max(
                self.carried_tol_rel * abs(carried.objective), self.carried_tol_abs))
        if rejected:
            cold = solve_dp(self.model, inputs, self.grid)
            best = min((plan, cold), key=_rank_plan)
            best.solve_time_s = plan.solve_time_s + cold.solve_time_s
            best.info = {**best.info,
                         "n_passes": plan.info["n_passes"] + cold.info["n_passes"],
                         "n_states": plan.info["n_states"] + cold.info["n_states"]}
            plan = best
        plan.info["warm_rejected"] = float(rejected)
        self._last = plan if plan.status is SolveStatus.OPTIMAL else None
        return plan

    def cold(self, inputs: HorizonInputs) -> Plan:
        return solve_dp(self.model, inputs, self.grid)

    def _carried(self, inputs: HorizonInputs) -> Plan | None:
        """The previous plan one step on (idle in its new last step), rolled out from the
        measured state; None if there is none to follow or it is not feasible."""
        last, m = self._last, self.model
        if last is None or self.grid.guide is None:
            return None
        if abs(float(inputs.e_bat0_wh) - float(last.e_bat_wh[0])) > (
                self.grid.tube_half_width_wh / 2) or abs(
                float(inputs.t_fr0_c) - float(last.t_fr_c[0])) > self.max_t_offset_c:
            return None
        u_fr, u_s = np.append(last.u_fr[1:], 0.0), np.append(last.u_s[1:], 0.0)
        # served only where there is demand now (a forecast may have changed), so that J
        # counts no reward for a load that is not there
        u_s *= np.asarray(inputs.secondary_wh[:m.n]) > 0
        fast = np.append(last.gamma[1:] > 1.0, False)  # where it charged past the normal cap
        gamma, t_fr, e_bat, ok = replay(self.grid.kernel)(m, inputs, u_fr, u_s, fast)
        if not ok.all():
            return None
        return Plan(u_fr=u_fr, u_s=u_s, gamma=gamma, t_fr_c=t_fr, e_bat_wh=e_bat,
                    objective=objective(m, u_s, gamma, t_fr, e_bat),
                    status=SolveStatus.OPTIMAL, gap=0.0)
