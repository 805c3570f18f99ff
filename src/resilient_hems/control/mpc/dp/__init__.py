"""The MPC problem solved by dynamic programming (the method: ``solver``). Its modules import
one way, each only those before it: ``grid`` (settings, actions, windows, interpolation:
what every pass shares), ``kernels`` (the passes as numba loops; ``_ckernels.c`` is their
C copy, built with the package), ``passes`` (the passes in numpy and in the kernels: the
C extension, or else numba's JIT), ``solver`` (a solve, the
refinement, warm starts). This package's names are the solver's."""

from resilient_hems.control.mpc.dp.grid import DEFAULT_GRID, DEFAULT_REFINE, DPGrid, RefineGrid
from resilient_hems.control.mpc.dp.solver import WarmDP, refine_plan, solve_dp, warm_up_kernels

__all__ = ["DEFAULT_GRID", "DEFAULT_REFINE", "DPGrid", "RefineGrid", "WarmDP", "refine_plan",
           "solve_dp", "warm_up_kernels"]
