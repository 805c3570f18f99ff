"""Reproduce the paper's Irma week: both controllers on the base system (size A), the
results table beside the paper's Table I, every time series, and the figures.

Runs the variants ``control.factory.REPRODUCTION``: ``baseline`` and ``mpc`` (the default
MPC: priority weights, the inverter and battery losses in the controller model) plus
``mpc_lossless`` (priority weights, the paper's lossless controller model) and
``mpc_paper`` (the paper's formulation exactly: its weights and its lossless model), each
through :func:`~resilient_hems.studies.scenario.run_scenario`. Each run's time series is
written as soon as it finishes, so an interrupted reproduction keeps what it computed,
and a rerun into the same folder reuses finished runs whose configuration matches.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, wait
from pathlib import Path
from typing import Any

import pandas as pd

from resilient_hems.config import ScenarioConfig, to_toml
from resilient_hems.control.factory import REPRODUCTION, variant_config
from resilient_hems.exogenous import Exogenous, build_exogenous
from resilient_hems.report.tables import markdown, results_rows
from resilient_hems.results import (
    inputs_hash,
    write_atomic,
    write_json,
    write_run_header,
    write_timeseries,
)
from resilient_hems.sim.loop import Progress
from resilient_hems.studies.scenario import run_scenario
from resilient_hems.studies.workers import manager, process_pool

PAPER_TABLE = {
    "baseline": {"fridge_violation_h_per_day": 7.1250, "secondary_not_served_pct": 57.0},
    "mpc": {"fridge_violation_h_per_day": 0.0416, "secondary_not_served_pct": 48.63},
}
"""Paper, Table I (base system, Irma week)."""

PAPER_SAMPLES_8_DAYS = {"baseline": 342, "mpc": 2}
"""7.125 and 0.0416 h/day are exactly 342 and 2 ten-minute samples over 8 days."""


ProgressFactory = Callable[[str, int], Progress]


def is_paper_week(cfg: ScenarioConfig) -> bool:
    """Whether ``cfg`` simulates the paper's period on its data (the bundled Irma week from
    its start, 7 days at 10 min), so that the paper's Table I is the reference."""
    default = ScenarioConfig()
    return cfg.simulation == default.simulation and cfg.weather.path == default.weather.path


def run_variant(
    cfg: ScenarioConfig,
    variant: str,
    exo: Exogenous,
    out: Path | None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Run one variant (or reuse its finished result in ``out``) and return its metrics."""
    vcfg = variant_config(cfg, variant)
    marker = None if out is None else out / f"metrics_{variant}.json"
    series = None if out is None else out / f"timeseries_{variant}.csv"
    if marker is not None and marker.exists() and series is not None and series.exists():
        done = json.loads(marker.read_text())
        if done.get("config_toml") == to_toml(vcfg):
            if progress is not None:
                progress(exo.n_steps, exo.n_steps)
            return done["metrics"]
    run = run_scenario(cfg, variant, exogenous=exo, progress=progress)
    ts, metrics, sim = run.timeseries, run.metrics, vcfg.simulation
    if is_paper_week(cfg):
        metrics["fridge_violation_h_per_day_over_8_days"] = (
            metrics["fridge_violation_samples"] * sim.step_s / 3600.0 / 8.0
        )
    if marker is not None and series is not None:
        # the series first: a marker exists only when its series is complete
        write_timeseries(series, ts)
        write_json(marker, {"config_toml": to_toml(vcfg), "metrics": metrics})
    return metrics


def _run_in_worker(
    cfg: ScenarioConfig, variant: str, exo: Exogenous, out: Path, queue: Any
) -> dict[str, Any]:
    every = max(exo.n_steps // 100, 1)

    def report(k: int, n: int) -> None:
        if k % every == 0 or k == n:
            queue.put((variant, k))

    return run_variant(cfg, variant, exo, out, report)


def _run_parallel(
    cfg: ScenarioConfig,
    variants: tuple[str, ...],
    exo: Exogenous,
    out: Path,
    bars: dict[str, Progress],
    workers: int,
) -> dict[str, dict[str, Any]]:
    with manager() as shared, process_pool(workers) as pool:
        queue = shared.Queue()
        futures = {v: pool.submit(_run_in_worker, cfg, v, exo, out, queue) for v in variants}
        pending = set(futures.values())
        while pending:
            _, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            while not queue.empty():
                name, k = queue.get()
                if name in bars:
                    bars[name](k, exo.n_steps)
        return {name: f.result() for name, f in futures.items()}


def reproduce(
    cfg: ScenarioConfig,
    out: Path,
    variants: tuple[str, ...] = REPRODUCTION,
    progress: ProgressFactory | None = None,
    workers: int = 1,
) -> dict[str, Any]:
    """Run every variant (``workers`` processes at once), write summary.json and the
    figures; return the summary."""
    exo = build_exogenous(cfg)
    out.mkdir(parents=True, exist_ok=True)
    write_run_header(out, cfg, inputs_hash(exo.pv_wh, exo.t_house_c, exo.secondary_wh))
    write_timeseries(out / "inputs.csv", inputs_frame(exo))
    bars = {} if progress is None else {v: progress(v, exo.n_steps) for v in variants}
    if workers > 1 and len(variants) > 1:
        results = _run_parallel(cfg, variants, exo, out, bars, workers)
    else:
        results = {v: run_variant(cfg, v, exo, out, bars.get(v)) for v in variants}
    summary: dict[str, Any] = {v: results[v] for v in variants}
    summary["paper"] = PAPER_TABLE
    write_json(out / "summary.json", summary)
    from resilient_hems.report.figures import reproduction_figures

    reproduction_figures(out, cfg, exo, list(variants))
    runs = {v: results[v] for v in variants}
    write_atomic(out / "table.md",
                 markdown(*results_rows(runs, PAPER_TABLE if is_paper_week(cfg) else None)))
    return summary


def inputs_frame(exo: Exogenous) -> pd.DataFrame:
    """The exogenous series of a run, with the weather they came from."""
    frame = exo.weather[["ghi", "dni", "temp_air", "wind_speed"]].copy()
    frame["pv_potential_wh"] = exo.pv_wh
    frame["t_house_c"] = exo.t_house_c
    frame["secondary_demand_wh"] = exo.secondary_wh
    return frame
