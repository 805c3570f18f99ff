"""Reproduce the paper's Irma week: both controllers on the base system (size A), the
results table beside the paper's Table I, every time series, and the figures.

Runs the variants ``control.factory.REPRODUCTION``: ``baseline`` and ``mpc`` (the default
MPC: priority weights, the inverter and battery losses in the controller model) plus
``mpc_lossless`` (priority weights, the paper's lossless controller model) and
``mpc_paper`` (the paper's formulation exactly: its weights and its lossless model), each
through :func:`~resilient_hems.studies.scenario.run_scenario`. Each run's time series is
written as soon as it finishes, so an interrupted reproduction keeps what it computed,
and a rerun into the same folder reuses finished runs whose configuration matches; a
disk that fills up ends the run with one message naming the file (``results.OutputError``),
and the same command resumes once there is space.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from resilient_hems.config import ScenarioConfig, to_toml
from resilient_hems.control.factory import REPRODUCTION
from resilient_hems.exogenous import Exogenous, build_exogenous
from resilient_hems.report.tables import markdown, results_rows
from resilient_hems.results import (
    file_sha256,
    inputs_hash,
    prepare_output_dir,
    record_files,
    write_atomic,
    write_json,
    write_run_header,
    write_timeseries,
    writing,
)
from resilient_hems.sim.loop import Progress
from resilient_hems.studies.scenario import (
    Scenario,
    Sections,
    resolve_scenario,
    run_scenario,
    with_options,
)
from resilient_hems.studies.workers import run_parallel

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
    scenario: Scenario,
    exo: Exogenous,
    out: Path | None,
    progress: Progress | None = None,
) -> tuple[dict[str, Any], str]:
    """Run one resolved scenario (or reuse its finished result in ``out``); its metrics and
    a note of what was done ("computed", "reused", or why a stored result was recomputed)."""
    variant, vcfg = scenario.name, scenario.config
    note = "computed"
    if out is not None:
        stored, note = _stored(out, variant, to_toml(vcfg))
        if stored is not None:
            if progress is not None:
                progress(exo.n_steps, exo.n_steps)
            return stored, note
    result = run_scenario(scenario, exogenous=exo, progress=progress)
    ts, metrics, sim = result.timeseries, result.metrics, vcfg.simulation
    if is_paper_week(vcfg):
        metrics["fridge_violation_h_per_day_over_8_days"] = (
            metrics["fridge_violation_samples"] * sim.step_s / 3600.0 / 8.0
        )
    if out is not None:
        # the series first: a marker exists only when its series is complete, and it
        # records the series' checksum so that only an intact series is ever reused
        series = out / f"timeseries_{variant}.csv"
        write_timeseries(series, ts)
        write_json(out / f"metrics_{variant}.json",
                   {"config_toml": to_toml(vcfg), "provenance": result.provenance,
                    "timeseries_sha256": file_sha256(series), "metrics": metrics})
    return metrics, note


def _stored(out: Path, variant: str, config_toml: str) -> tuple[dict[str, Any] | None, str]:
    """The metrics of a finished run of ``variant`` in ``out`` if its record is intact,
    was made with ``config_toml`` and its series verifies; else None and why."""
    marker, series = out / f"metrics_{variant}.json", out / f"timeseries_{variant}.csv"
    if not marker.exists():
        return None, "computed"
    try:
        done = json.loads(marker.read_text())
        metrics, recorded = done["metrics"], done.get("timeseries_sha256")
    except (ValueError, KeyError, TypeError, UnicodeDecodeError):
        return None, f"recomputed: {marker.name} was damaged"
    if done.get("config_toml") != config_toml:
        return None, "recomputed: the configuration changed"
    if not series.exists():
        return None, f"recomputed: {series.name} was missing"
    if recorded != file_sha256(series):
        return None, f"recomputed: {series.name} did not match its checksum"
    return metrics, "reused"


RESULT_FILES = ("timeseries_*.csv", "metrics_*.json", "summary.json", "table.md", "fig*.png",
                "inputs.png", "inputs.csv")
"""What a reproduction writes besides config.toml and provenance.json."""


def _remove_foreign(out: Path, config_toml: str) -> list[str]:
    """Remove the results of an earlier run of another scenario from ``out`` (only files a
    reproduction writes); their names."""
    previous = out / "config.toml"
    if not previous.exists() or previous.read_text(errors="replace") == config_toml:
        return []
    removed = sorted({p.name for pattern in RESULT_FILES for p in out.glob(pattern)})
    for name in removed:
        (out / name).unlink()
    return removed


Notes = Callable[[str], None]


def reproduce(
    cfg: ScenarioConfig,
    out: Path,
    variants: tuple[str, ...] = REPRODUCTION,
    progress: ProgressFactory | None = None,
    workers: int = 1,
    notes: Notes | None = None,
    options: Sequence[tuple[str, Sections]] = (),
) -> dict[str, Any]:
    """Run every variant on ``cfg`` (as read) with ``options`` (the command line's layers:
    ``scenario.resolve_scenario``), ``workers`` processes at once; write summary.json and
    the figures; return the summary. ``notes`` is told what was reused, recomputed (and
    why) or removed from ``out``."""
    say = notes or (lambda _text: None)
    scenarios = {v: resolve_scenario(cfg, v, options=options) for v in variants}
    base = with_options(cfg, options)  # the folder's scenario: what no variant sets
    prepare_output_dir(out)
    exo = build_exogenous(base)
    removed = _remove_foreign(out, to_toml(base))
    if removed:
        say(f"removed {len(removed)} file(s) of an earlier run of another scenario: "
            f"{', '.join(removed)}")
    write_run_header(out, base, inputs_hash(exo.pv_wh, exo.t_house_c, exo.secondary_wh))
    write_timeseries(out / "inputs.csv", inputs_frame(exo))
    bars = {} if progress is None else {v: progress(v, exo.n_steps) for v in variants}
    if workers > 1 and len(variants) > 1:
        done = run_parallel(run_variant, {v: (scenarios[v], exo, out) for v in variants},
                            workers, bars, exo.n_steps)
    else:
        done = {v: run_variant(scenarios[v], exo, out, bars.get(v)) for v in variants}
    for v in variants:
        if done[v][1] != "computed":
            say(f"{v}: {done[v][1]}")
    runs = {v: done[v][0] for v in variants}
    summary: dict[str, Any] = {**runs, "paper": PAPER_TABLE}
    from resilient_hems.report.figures import reproduction_figures

    with writing(out):  # matplotlib's errors name no file
        reproduction_figures(out, base, exo, list(variants))
    write_atomic(out / "table.md",
                 markdown(*results_rows(runs, PAPER_TABLE if is_paper_week(base) else None)))
    # last of the results: a folder with a summary has its table and figures too
    write_json(out / "summary.json", summary)
    record_files(out)
    return summary


WEATHER_UNITS = {"ghi": "ghi_w_m2", "dni": "dni_w_m2", "temp_air": "temp_air_c",
                 "wind_speed": "wind_speed_m_s"}
"""The weather columns of inputs.csv, named with their units."""


def inputs_frame(exo: Exogenous) -> pd.DataFrame:
    """The exogenous series of a run, with the weather they came from."""
    frame = exo.weather[list(WEATHER_UNITS)].rename(columns=WEATHER_UNITS)
    frame["pv_potential_wh"] = exo.pv_wh
    frame["t_house_c"] = exo.t_house_c
    frame["secondary_demand_wh"] = exo.secondary_wh
    return frame
