"""The sizing study (the paper's section IV-A, Table II and fig. 8): the scenario's week on
every PV + battery size with every controller, resiliency against system cost, and the
paper's claim that the baseline needs twice the cost for the MPC's resiliency on system A.

Each run is ``run_scenario(resolve_scenario(cfg, controller, system=size))``
(:func:`sizing_runs`; the same sized scenario as ``hems resilience`` builds,
``System.apply``) in a worker process (:func:`~resilient_hems.studies.workers.process_pool`,
MPC runs first: they take about a minute a week, the baseline a few seconds). A finished
run leaves, in ``out/runs/``, its time series and then its marker
``<size>_<controller>.json`` (the configuration as TOML, its provenance and the metrics),
each written atomically; a rerun into the same folder reuses a run only when both files
exist and the marker's TOML equals the run's configuration.

Outputs: ``sizing.json`` (``rows``: one per size and controller; ``claim``: the cost
comparison), ``sizing.md`` (the table and the claim), ``fig8_resiliency_vs_cost.png``,
``config.toml`` and ``provenance.json``.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from resilient_hems.config import ScenarioConfig, to_toml
from resilient_hems.control.factory import VARIANTS
from resilient_hems.exogenous import build_exogenous
from resilient_hems.report.tables import markdown
from resilient_hems.results import (
    inputs_hash,
    prepare_output_dir,
    provenance,
    write_atomic,
    write_json,
    write_timeseries,
)
from resilient_hems.sim.loop import Progress
from resilient_hems.sim.record import Col
from resilient_hems.studies.scenario import Scenario, resolve_scenario, run_scenario
from resilient_hems.studies.workers import run_parallel
from resilient_hems.systems import PAPER_SIZES, System

ProgressFactory = Callable[[str, int], Progress]
"""``factory(name, total_steps)`` -> a run's progress callback ``(k, n)``."""

SIZING_CONTROLLERS = ("baseline", "mpc")
"""The controllers of the study (the paper ran the MPC on size A only; we run all)."""

CLAIM_MEASURES = ("fridge_not_served_h_per_day", "fridge_violation_h_per_day")
"""The resiliency measures the cost claim is checked on (h/day; lower is better)."""

ROW_METRICS = (
    "fridge_not_served_h_per_day",
    "primary_resiliency_h_per_day",
    "fridge_violation_h_per_day",
    "fridge_violation_samples",
    "secondary_not_served_pct",
    "food_safe_usda",
    "food_safe_cdc",
    "food_unsafe_since_usda",
    "food_unsafe_since_cdc",
    "fast_charge_steps",
    "charge_above_normal_limit_steps",
    "pv_spilled_at_charge_limit_wh",
    "pv_spilled_wh",
    "pv_potential_wh",
    "battery_charge_wh",
    "battery_min_wh",
    "shortfall_steps",
    "fridge_energy_wh_per_day",
    "normal_charge_limit_wh_per_step",
    "fallback_steps",
    "previous_plan_steps",
    "safe_default_steps",
    "days",
)
"""The metrics copied into a row of ``sizing.json`` (the run's marker keeps them all)."""

_TOL = 1e-9  # h/day: "at most the MPC's value" compares floats computed the same way


@dataclass(frozen=True)
class SizingRun:
    """One run of the study: a size, a controller and the scenario resolved for both."""

    size: str
    controller: str
    scenario: Scenario

    @property
    def key(self) -> str:
        return f"{self.size}_{self.controller}"

    @property
    def config(self) -> ScenarioConfig:
        return self.scenario.config


def sizing_runs(cfg: ScenarioConfig, sizes: Mapping[str, System],
                controllers: Sequence[str]) -> list[SizingRun]:
    """Every size with every controller, in that order: ``cfg`` sized by
    :meth:`System.apply` (its battery-limit reading kept), through
    ``scenario.resolve_scenario``."""
    return [SizingRun(name, kind, resolve_scenario(cfg, kind, system=system))
            for name, system in sizes.items() for kind in controllers]


def check_choices(sizes: Mapping[str, System], controllers: Sequence[str]) -> None:
    """Raise ValueError, naming the known choices, for an empty or unknown selection."""
    if not sizes:
        raise ValueError("no system size chosen")
    if not controllers:
        raise ValueError("no controller chosen")
    unknown = [c for c in controllers if c not in VARIANTS]
    if unknown:
        raise ValueError(f"unknown controller {unknown[0]!r}; choose from {', '.join(VARIANTS)}")
    if len(set(controllers)) != len(controllers) or len(set(sizes)) != len(sizes):
        raise ValueError("a size or controller is given twice")


def run_derived_metrics(ts: pd.DataFrame, cfg: ScenarioConfig) -> dict[str, Any]:
    """Metrics of the charge limit and the fridge energy, from a run's step records.

    Returns
    -------
    dict
        ``normal_charge_limit_wh_per_step`` [Wh]: the normal-mode limit E_c per step;
        ``charge_above_normal_limit_steps`` [-]: steps that stored more than E_c (only fast
        charging can); ``pv_spilled_at_charge_limit_wh`` [Wh]: PV spilled in steps whose
        charge sat at the commanded per-step cap (rate x E_c), i.e. lost to the limit and
        not to a full battery or a charge switched off; ``fridge_energy_wh_per_day``
        [Wh/day]: compressor energy drawn, per simulated day.
    """
    step_s = cfg.simulation.step_s
    limit = cfg.battery.charge_wh_per_step(step_s)
    charge = ts[Col.PLANT_CHARGE_WH.value].to_numpy(dtype=float)
    spilled = ts[Col.PLANT_PV_SPILLED_WH.value].to_numpy(dtype=float)
    cap = np.maximum(ts[Col.CMD_RATE.value].to_numpy(dtype=float), 1.0) * limit
    # 1e-6 Wh: the plant's min() returns the cap itself, so "at the cap" is an equality
    # up to float noise; the same tolerance keeps float noise out of "spilled"
    at_cap = (charge >= cap - 1e-6) & (spilled > 1e-6)
    days = len(ts) * step_s / 86400.0
    return {
        "normal_charge_limit_wh_per_step": limit,
        "charge_above_normal_limit_steps": int((charge > limit + 1e-6).sum()),
        "pv_spilled_at_charge_limit_wh": float(spilled[at_cap].sum()),
        "fridge_energy_wh_per_day": float(ts[Col.FRIDGE_ENERGY_WH.value].sum() / days),
    }


def _paths(out: Path, run: SizingRun) -> tuple[Path, Path]:
    runs = out / "runs"
    return runs / f"{run.key}.json", runs / f"timeseries_{run.key}.csv"


def reusable_metrics(out: Path, run: SizingRun) -> dict[str, Any] | None:
    """The metrics of ``run`` finished earlier in ``out``, or None when there is no
    complete earlier run of exactly this configuration (a marker that does not parse,
    e.g. from a disk that filled up, counts as none)."""
    marker, series = _paths(out, run)
    if not (marker.exists() and series.exists()):
        return None
    try:
        done = json.loads(marker.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(done, dict) or done.get("config_toml") != _run_toml(run):
        return None
    metrics = done.get("metrics")
    return metrics if isinstance(metrics, dict) else None


def _run_toml(run: SizingRun) -> str:
    return to_toml(run.scenario.config)


def execute_run(out: Path, run: SizingRun, progress: Progress | None = None) -> dict[str, Any]:
    """Simulate ``run``, write its time series and then its marker; return its metrics."""
    exo = build_exogenous(run.config)
    result = run_scenario(run.scenario, exogenous=exo, progress=progress)
    metrics = {**result.metrics, **run_derived_metrics(result.timeseries, run.config),
               "inputs_sha256": inputs_hash(exo.pv_wh, exo.t_house_c, exo.secondary_wh)}
    marker, series = _paths(out, run)
    # the series first: a marker exists only when its series is complete
    write_timeseries(series, result.timeseries)
    write_json(marker, {"size": run.size, "controller": run.controller,
                        "config_toml": _run_toml(run), "provenance": result.provenance,
                        "metrics": metrics})
    return metrics


def sizing_row(run: SizingRun, system: System, metrics: Mapping[str, Any]) -> dict[str, Any]:
    """The row of one run: the size's parts and cost, the controller, and its metrics."""
    return {"size": run.size, "panels": system.panels, "batteries": system.batteries,
            "cost_usd": system.cost_usd, "controller": run.controller,
            **{k: metrics.get(k) for k in ROW_METRICS}}


def cost_claim(
    rows: Sequence[Mapping[str, Any]],
    reference: tuple[str, str] = ("A", "mpc"),
    challenger: str = "baseline",
    measures: Sequence[str] = CLAIM_MEASURES,
) -> dict[str, Any]:
    """The paper's claim, from the rows: the cheapest size at which ``challenger`` does at
    least as well (a value at most the reference's) as ``reference`` = (size, controller)
    on each measure, and that size's cost over the reference's.

    Returns
    -------
    dict
        ``reference`` (size, controller, cost_usd), ``challenger`` and, per measure,
        ``{"reference_value", "reached", "size", "cost_usd", "value", "cost_ratio",
        "best_size", "best_value", "largest_cost_ratio_studied"}``: ``reached`` is False
        (and size, cost, value and ratio None) when no size studied is good enough; then
        the claim's ratio is above ``largest_cost_ratio_studied``. ``best_*`` is the
        challenger's best value on that measure (the cheapest size on a tie). With no
        reference row: ``{"available": False, "reason": ...}``.
    """
    size, controller = reference
    ref = next((r for r in rows if r["size"] == size and r["controller"] == controller), None)
    mine = [r for r in rows if r["controller"] == challenger]
    if ref is None or not mine:
        return {"available": False,
                "reason": f"needs the rows of {controller} on {size} and of {challenger}"}
    # stable sort: rows keep the study's order between equal costs
    by_cost = sorted(mine, key=lambda r: r["cost_usd"])
    out: dict[str, Any] = {
        "available": True,
        "reference": {"size": size, "controller": controller, "cost_usd": ref["cost_usd"]},
        "challenger": challenger,
    }
    for m in measures:
        target = float(ref[m])
        hit = next((r for r in by_cost if float(r[m]) <= target + _TOL), None)
        best = min(by_cost, key=lambda r: float(r[m]))
        out[m] = {
            "reference_value": target,
            "reached": hit is not None,
            "size": None if hit is None else hit["size"],
            "cost_usd": None if hit is None else hit["cost_usd"],
            "value": None if hit is None else float(hit[m]),
            "cost_ratio": None if hit is None else hit["cost_usd"] / ref["cost_usd"],
            "best_size": best["size"],
            "best_value": float(best[m]),
            "largest_cost_ratio_studied": by_cost[-1]["cost_usd"] / ref["cost_usd"],
        }
    return out


_MEASURE_TEXT = {"fridge_not_served_h_per_day": "fridge not served",
                 "fridge_violation_h_per_day": "fridge temperature violation"}


def claim_lines(claim: Mapping[str, Any]) -> list[str]:
    """The claim as sentences, one per measure."""
    if not claim.get("available"):
        return [f"claim not computed: {claim.get('reason', '')}"]
    ref, who = claim["reference"], claim["challenger"]
    lines = []
    for m in CLAIM_MEASURES:
        c = claim.get(m)
        if c is None:
            continue
        head = (f"{_MEASURE_TEXT.get(m, m)}: {ref['controller']} on {ref['size']} "
                f"(${ref['cost_usd']:.0f}) {c['reference_value']:.3f} h/day; ")
        if c["reached"]:
            lines.append(head + f"{who} reaches it first on {c['size']} (${c['cost_usd']:.0f}, "
                         f"{c['value']:.3f} h/day): cost ratio {c['cost_ratio']:.2f}")
        else:
            lines.append(head + f"{who} does not reach it on any size studied (best "
                         f"{c['best_value']:.3f} h/day on {c['best_size']}): the cost ratio "
                         f"is above {c['largest_cost_ratio_studied']:.2f}")
    return lines


def _food(safe: Any, since: Any) -> str:
    """"safe", the local time from which the food counts as unsafe ("09-12 03:30"), or
    "unknown" for a run without a verdict (never "safe" for want of data)."""
    if safe is None:
        return "unknown"
    if safe:
        return "safe"
    text = str(since or "")
    return text[5:16].replace("T", " ") if text else "unsafe"


def _num(x: Any, fmt: str) -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def table_rows(rows: Sequence[Mapping[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """(column titles, rows of text) of the sizing table."""
    cols = ["size", "panels", "batteries", "cost $", "controller", "fridge not served h/day",
            "primary resiliency h/day", "fridge violation h/day", "secondary not served %",
            "food USDA (unsafe from)", "food CDC (unsafe from)", "fast-charge steps",
            "PV spilled kWh", "fridge kWh/day"]
    text = []
    for r in rows:
        text.append([
            r["size"], str(r["panels"]), str(r["batteries"]), f"{r['cost_usd']:.0f}",
            r["controller"], _num(r["fridge_not_served_h_per_day"], ".3f"),
            _num(r["primary_resiliency_h_per_day"], ".3f"),
            _num(r["fridge_violation_h_per_day"], ".4f"),
            _num(r["secondary_not_served_pct"], ".2f"),
            _food(r["food_safe_usda"], r["food_unsafe_since_usda"]),
            _food(r["food_safe_cdc"], r["food_unsafe_since_cdc"]),
            _num(r["fast_charge_steps"], "d"),
            _num(None if r["pv_spilled_wh"] is None else r["pv_spilled_wh"] / 1e3, ".2f"),
            _num(None if r["fridge_energy_wh_per_day"] is None
                 else r["fridge_energy_wh_per_day"] / 1e3, ".3f"),
        ])
    return cols, text


def _scenario(cfg: ScenarioConfig) -> dict[str, Any]:
    sim = cfg.simulation
    return {"start": sim.start.isoformat(), "days": sim.days, "step_s": sim.step_s,
            "weather": cfg.weather.path or "bundled Irma week",
            "battery_rate_basis": cfg.battery.rate_basis.value}


def run_sizing(
    cfg: ScenarioConfig,
    out: Path,
    sizes: Mapping[str, System] = PAPER_SIZES,
    controllers: Sequence[str] = SIZING_CONTROLLERS,
    workers: int = 2,
    progress: ProgressFactory | None = None,
) -> dict[str, Any]:
    """Run every size with every controller (``workers`` processes at once, finished runs
    in ``out`` reused) and write the study's files; return the content of sizing.json.

    Parameters
    ----------
    cfg : ScenarioConfig
        The scenario; its PV and battery sections are replaced by each size's
        (:meth:`System.apply`), everything else (period, weather, loads, battery-limit
        reading, controller settings) is kept.
    out : pathlib.Path
        Results folder (created).
    sizes : Mapping[str, System]
        Sizes by name, in the order of the rows (default: the paper's A-F).
    controllers : Sequence[str]
        Controller variants (names of ``control.factory.VARIANTS``).
    workers : int
        Worker processes; 1 runs everything in this process.
    progress : ProgressFactory or None
        Makes one progress callback per run, named ``"<size> <controller>"``.

    Returns
    -------
    dict
        ``{"scenario", "rows", "claim"}`` as written to ``sizing.json``.

    Raises
    ------
    ValueError
        On an empty or unknown choice of sizes or controllers; ``ConfigError`` for a size
        that is not a valid scenario, ``OutputError`` for an ``out`` that cannot be a
        folder (both ValueErrors).
    """
    check_choices(sizes, controllers)
    prepare_output_dir(out)
    runs = sizing_runs(cfg, sizes, controllers)
    n = cfg.simulation.n_steps
    bars = {} if progress is None else {r.key: progress(f"{r.size} {r.controller}", n)
                                        for r in runs}
    metrics: dict[str, dict[str, Any]] = {}
    todo = []
    for r in runs:
        done = reusable_metrics(out, r)
        if done is None:
            todo.append(r)
            continue
        metrics[r.key] = done
        if r.key in bars:
            bars[r.key](n, n)
    # longest first (an MPC week takes ~1 min, a baseline week seconds): the baselines
    # then fill the workers' idle time at the end instead of an MPC run starting last
    todo.sort(key=lambda r: VARIANTS[r.controller].kind == "baseline")
    if workers > 1 and len(todo) > 1:
        metrics.update(run_parallel(execute_run, {r.key: (out, r) for r in todo}, workers,
                                    bars, n))
    else:
        metrics.update({r.key: execute_run(out, r, bars.get(r.key)) for r in todo})
    rows = [sizing_row(r, sizes[r.size], metrics[r.key]) for r in runs]
    result = {"scenario": _scenario(cfg), "rows": rows, "claim": cost_claim(rows)}
    write_json(out / "sizing.json", result)
    write_atomic(out / "sizing.md", markdown(*table_rows(rows)) + "\n"
                 + "".join(f"- {line}\n" for line in claim_lines(result["claim"])))
    write_atomic(out / "config.toml", to_toml(cfg))
    # one hash for the folder: of every run's own inputs hash, in row order
    digest = hashlib.sha256("".join(str(metrics[r.key].get("inputs_sha256", ""))
                                    for r in runs).encode()).hexdigest()
    write_json(out / "provenance.json", provenance(cfg, digest))
    from resilient_hems.report.sizing_figures import resiliency_vs_cost

    resiliency_vs_cost(rows, out / "fig8_resiliency_vs_cost.png")
    return result
