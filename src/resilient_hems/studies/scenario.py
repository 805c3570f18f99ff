"""One scenario, one controller variant, one run: the unit task of every study.

:func:`run_scenario` is a pure function of picklable inputs (a scenario as one variant
runs it, from ``control.factory.resolve``, and optionally a weather frame) with no
module-level state, so it can run in any worker process (``hems simulate``, ``hems
reproduce``, ``hems sizing``, ``hems resilience`` and ``hems study`` all call it; the bench
builds the same parts with its own solver). The assembly is one path: the configuration is
resolved once (defaults, then the user's TOML, the command line's options (``[faults]``,
``[weather]``: sections no variant sets, so their order with the variant's is immaterial),
a system size, then the variant's ``[controller]`` overrides, each named in one line where
it replaces a value the TOML set: ``control.factory.overridden_settings``), and from the
resolved scenario come the exogenous series (``build_exogenous``), the supervised
controller (``make_controller``) and, in ``sim.loop.run_closed_loop``, the simulated house,
the forecaster (``[forecast]``), the estimator (``[estimator]``), the fault wrappers
(``[faults]``) and the sink. The resolved scenario is what a study writes as a run's
provenance (``hems reproduce``: ``metrics_<variant>.json``'s ``config_toml``; the year and
``hems study`` tasks: their key, a hash of its TOML).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from resilient_hems.control.factory import VariantRun, make_controller
from resilient_hems.exogenous import Exogenous, build_exogenous
from resilient_hems.metrics import run_metrics
from resilient_hems.sim.loop import Progress, run_closed_loop
from resilient_hems.sim.record import FrameSink, ParquetSink


@dataclass(frozen=True)
class RunResult:
    """A run's time series (the step records) and its flat metrics."""

    timeseries: pd.DataFrame
    metrics: dict[str, Any]


def run_scenario(
    run: VariantRun,
    weather: pd.DataFrame | None = None,
    *,
    exogenous: Exogenous | None = None,
    progress: Progress | None = None,
    parquet: Path | None = None,
) -> RunResult:
    """Simulate ``run`` (a scenario as one controller variant runs it:
    ``control.factory.resolve(config, name)``) on ``weather`` (default: the
    configuration's).

    ``exogenous`` reuses series already built from the same configuration and weather;
    ``parquet`` also writes the records to that file as the run goes."""
    cfg = run.config
    exo = build_exogenous(cfg, weather) if exogenous is None else exogenous
    sink = FrameSink() if parquet is None else ParquetSink(parquet)
    ts = run_closed_loop(cfg, make_controller(run), exo, progress, sink)
    sim = cfg.simulation
    return RunResult(ts, run_metrics(ts, sim.step_s, cfg.fridge.t_low_c, cfg.fridge.t_high_c,
                                     food=cfg.food_safety.rules()))
