"""The benchmark behind ``hems bench``: how fast the MPC is, how good its decisions are, how
much memory a run takes, and how the same problem fares through a general modelling layer.

Cases (closed loops on the paper's Irma week, system A, ``days`` long):

* ``mpc``: the default MPC as shipped (priority weights, ``controller.solver``);
* ``mpc_paper``: the paper's formulation exactly (its weights, its lossless controller
  model), same solver;
* ``baseline``: the rule-based controller, for scale;
* ``quality``: a 1-day case (the first day) with the shipped MPC and a reference MPC that
  solves the same objective much more exactly (:class:`ReferenceSolve`: the dynamic
  programme on a grid 4x finer in the states, :data:`FINE_GRID`, then HiGHS to
  ``ref_gap`` = 0.01 % in ``ref_loop_limit_s`` from that plan, keeping the better plan;
  with ``reference="dp_fine"``, as in ``--quick``, the fine DP alone). Their closed-loop
  metrics must agree within one 10-min step of fridge violation and one percentage point
  (or one step, if larger: 1.1 pp on one day) of secondary not served. On a sample of the
  shipped solves HiGHS is run to ``ref_gap`` in ``ref_limit_s`` from the shipped plan; its
  dual bound is a valid lower bound of the optimum, so ``(J_shipped - bound) / abs(bound)``
  is a proven upper bound of that solve's relative gap. The stated guarantee checked is
  :data:`GUARANTEE_REL_GAP` (1 %).
* ``pulp_highs`` / ``pulp_cbc``: for every MPC case, a fixed sample of horizons (every
  ``sample_every``-th step, the states taken from the shipped closed loop so that all
  solvers see the same problem) is solved (a) by the shipped solver, (b) by the same MILP
  rebuilt from scratch every step in PuLP and solved by HiGHS, (c) the same PuLP model on
  CBC, each with ``limit_s`` and a 1 % gap. Every solution is replayed through
  ``simulate_model`` and scored by ``objective`` so the objectives are comparable, and each
  is compared with the best HiGHS dual bound of that horizon (the reference run and (b)).
  The figure is the ratio of median per-solve times, (b)/(a) and (c)/(a).

Each closed-loop case runs in a fresh Python process (one at a time, so timings do not
compete), which reports its own peak resident memory: the memory of one sweep worker.

Gaps as the solvers report them: HiGHS (primal - dual) / abs(primal), CBC (primal - dual)
/ abs(dual). ``gap_vs_bound`` is always (replayed J - best dual bound) / abs(bound).
"""

from resilient_hems.studies.bench.options import (
    CASES,
    KNOWN_CASES,
    BenchOptions,
    parse_cases,
    quick_options,
)
from resilient_hems.studies.bench.pulp_model import build_pulp_milp, solve_pulp
from resilient_hems.studies.bench.records import replay
from resilient_hems.studies.bench.report import markdown, tables
from resilient_hems.studies.bench.run import run_bench

__all__ = [
    "CASES",
    "KNOWN_CASES",
    "BenchOptions",
    "build_pulp_milp",
    "markdown",
    "parse_cases",
    "quick_options",
    "replay",
    "run_bench",
    "solve_pulp",
    "tables",
]
