"""What ``hems bench`` runs: the cases, the stated guarantee, the targets, the options."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from resilient_hems.control.mpc.dp import DEFAULT_REFINE, DPGrid, RefineGrid
from resilient_hems.sim.loop import Progress
from resilient_hems.systems import PAPER_SIZES

CASES = ("mpc", "mpc_paper", "mpc_size_f", "mpc_1mwh", "baseline", "quality", "pulp_highs",
         "pulp_cbc", "dp_numpy", "highs_lp")
"""The default cases."""

EXTRA_CASES = ("mpc_hybrid", "mpc_numpy")
"""Cases run only when named: ``mpc_hybrid`` is the default MPC with solver = "hybrid"
(the DP's plan as MIP start, HiGHS proves the 1 % gap or stops at its time limit);
``mpc_numpy`` the default MPC on the DP's numpy passes (solver = "dp_numpy")."""

KNOWN_CASES = CASES + EXTRA_CASES

MPC_CASES = ("mpc", "mpc_paper", "mpc_size_f", "mpc_1mwh", "mpc_hybrid", "mpc_numpy")
"""The closed-loop MPC cases: variants of ``control.factory.VARIANTS``, or the default MPC
on another system (:data:`SYSTEMS`)."""

SYSTEMS = {
    # the paper's size F (systems.PAPER_SIZES, as the sizing study builds it): 6 panels, two
    # strings of two batteries, so 10.8 kWh with the charge and discharge limits doubled
    # (E_c = 270 Wh a step); the Irma week's PV (at most 235 Wh a step) stays below E_c, so
    # the fast mode never binds here: the DP's "sunny" unit tests cover it
    "mpc_size_f": PAPER_SIZES["F"].overrides(),
    # a battery 230 times system A's usable range, the configuration's largest: the guide
    # pass coarsens to DPGrid.max_e_cells cells (the case's "dp_grid" record says so)
    "mpc_1mwh": {"battery": {"capacity_wh": 1e6, "initial_energy_wh": 1e6}},
}
"""Cases that run the default MPC on another system: the scenario's overrides."""

SYSTEM_DAYS = {"mpc_1mwh": 1}
"""Cases that run fewer days than ``BenchOptions.days`` (a memory and grid check)."""

COMPARED = ("mpc", "mpc_paper", "mpc_size_f")
"""The MPC cases whose sampled horizons are solved by every method."""

SAMPLE_METHODS = ("pulp_highs", "pulp_cbc", "dp_numpy", "highs_lp")
"""Methods run on the sampled horizons when named among the cases: (b), (c), the DP's
numpy passes (the solver before the compiled kernels), HiGHS's LP relaxation (a bound
only: how fast the problem could be solved without integers)."""

GUARANTEE_REL_GAP = 0.01
"""Stated optimality guarantee of a shipped solve: (J - J_best) / |J_best| <= 1 %, where
J_best is the best plan any method finds for that horizon (the DP on FINE_GRID, HiGHS to
0.01 % from the better start, (b) and (c)); where HiGHS's dual bound closes, J_best is
proven optimal to 0.01 % and the gap is a proven one."""

SHIPPED_GRID = DPGrid()
FINE_GRID = replace(SHIPPED_GRID, t_step_c=SHIPPED_GRID.t_step_c / 2,
                    e_step_wh=SHIPPED_GRID.e_step_wh / 2,
                    t_coarse_step_c=SHIPPED_GRID.t_coarse_step_c / 2,
                    tube_half_width_wh=2 * SHIPPED_GRID.tube_half_width_wh,
                    refine=RefineGrid(DEFAULT_REFINE.e_step_wh / 2,
                                      2 * DEFAULT_REFINE.half_width_wh))
"""Reference grid: half the shipped spacing in both states (4x the cells), coarse part too,
and a tube twice as wide; the refinement's battery grid likewise halved and twice as wide."""

TARGETS = {
    "solve_time_median_s": 0.008,
    "solve_time_p95_s": 0.012,
    "solve_time_max_s": 0.060,
    "closed_loop_s": 10.0,  # for 7 days, build included; scaled by days / 7
    "ratio_pulp_highs": 10.0,
    "ratio_pulp_cbc": 30.0,
    "ratio_dp_numpy": 3.0,
    "peak_rss_mb": 300.0,
    "every_solve_gap": 0.0075,
}
"""The issue's targets for the default MPC (priority weights, size A, Irma week); the same
for the paper's formulation and for size F (the cases in :data:`COMPARED`)."""

ProgressFactory = Callable[[str, int], Progress]


@dataclass(frozen=True)
class BenchOptions:
    """What to run. ``quick`` settings (for CI) come from :func:`quick_options`."""

    days: int = 7
    cases: tuple[str, ...] = CASES
    sample_every: int = 36  # steps between sampled horizons for (b)/(c)
    limit_s: float = 5.0  # per-solve time limit of (b) and (c)
    mip_rel_gap: float = 0.01  # gap of (b) and (c)
    ref_gap: float = 1e-4  # gap asked of the HiGHS reference
    ref_limit_s: float = 20.0  # time limit of the HiGHS reference on sampled horizons
    ref_loop_limit_s: float = 5.0  # its limit per step of the 1-day reference closed loop
    quality_every: int = 12  # steps between the 1-day solves checked against the bound
    check_every: int = 1  # steps between the mpc loop's solves checked against FINE_GRID
    certify_limit_s: float | None = None  # HiGHS limit per checked solve for a proof; None: no
    check_jobs: int = 1  # worker processes of the every-solve check
    threads: int = 1  # solver threads of (b), (c) and the reference
    reference: str = "milp"  # 1-day reference loop: "milp" (fine DP + HiGHS) or "dp_fine"
    isolate: bool = True  # each closed loop in a fresh process (peak RSS per case)
    quick: bool = False

    def __post_init__(self) -> None:
        unknown = [c for c in self.cases if c not in KNOWN_CASES]
        if unknown:
            raise ValueError(
                f"unknown bench case(s) {', '.join(unknown)}; "
                f"choose from {', '.join(KNOWN_CASES)}"
            )
        if self.days < 1:
            raise ValueError(f"days must be >= 1, got {self.days}")
        for name in ("sample_every", "quality_every", "check_every", "check_jobs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.reference not in ("milp", "dp_fine"):
            raise ValueError(f"reference must be 'milp' or 'dp_fine', got {self.reference!r}")
        for name in ("limit_s", "ref_limit_s", "ref_loop_limit_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.certify_limit_s is not None and not self.certify_limit_s > 0:
            raise ValueError(f"certify_limit_s must be positive, got {self.certify_limit_s}")


def quick_options(**overrides: Any) -> BenchOptions:
    """Settings for CI: one day, a few samples, short limits."""
    base = {"days": 1, "sample_every": 72, "limit_s": 1.0, "ref_limit_s": 1.0,
            "quality_every": 72, "check_every": 24, "reference": "dp_fine", "quick": True}
    return BenchOptions(**{**base, **overrides})


def parse_cases(text: str | None) -> tuple[str, ...]:
    """``"mpc,baseline"`` -> ("mpc", "baseline"); empty or None -> all cases."""
    if not text:
        return CASES
    cases = tuple(c.strip() for c in text.split(",") if c.strip())
    unknown = [c for c in cases if c not in KNOWN_CASES]
    if unknown:
        raise ValueError(
            f"unknown bench case(s) {', '.join(unknown)}; choose from {', '.join(KNOWN_CASES)}"
        )
    return cases or CASES
