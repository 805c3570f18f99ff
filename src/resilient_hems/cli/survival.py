"""``hems survival``: will the food survive? Survival curves over the outage starts of a year
(every H hours) and outage lengths (1 h to D days), for a grid of sizes and controllers, on
the task engine of ``hems resilience`` (``studies.survival``).

Like ``hems resilience``: resumable (the same command again computes only what is not on
disk), a bad option is one line with exit code 2, and SIGINT or SIGTERM stores what is done
and ends with "interrupted: N of M tasks stored; rerun the same command to resume" and exit
code 130 or 143 (``cli.resilience.interruptible``)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich import box
from rich.table import Table

from resilient_hems.cli.common import (
    CPUS,
    BatchOpt,
    ConfigOpt,
    FlushOpt,
    RetryOpt,
    SchedulerOpt,
    UserError,
    WorkersOpt,
    controller_names,
    note,
    note_overrides,
    out_console,
    target_controller,
    user_errors,
)
from resilient_hems.cli.resilience import (
    interruptible,
    parse_sizes,
    print_cheapest,
    run_study,
    said_done,
)
from resilient_hems.config import load_config
from resilient_hems.systems import PAPER_SIZES

app = typer.Typer(add_completion=False)

QUICK_STARTS = 2
"""``--quick``: the first two starts, one day each, system A (unless sizes are given)."""

_SHOWN_H = (24, 72, 168)
"""Durations [h] of the printed table's shares (those within the study's outages)."""


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def _hours(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def print_survival(summary: dict[str, Any]) -> None:
    """Per size and controller: the starts, the resilience hours (min/mean/max) and the
    shares surviving 1, 3 and 7 days (those within the study's outages) by each criterion;
    where a larger system survived less than a smaller one (``size_order``); then, if
    asked, the cheapest sizes."""
    study = summary["study"]
    shown = [h for h in _SHOWN_H if h <= study["max_h"]] or [study["max_h"]]
    table = Table(title=f"{study['starts']} outage starts every {study['start_every_h']} h "
                        f"from {study['first_start'][:16]}, up to {study['max_days']:g} d: "
                        "resilience hours (fridge served from the start), share of starts "
                        "survived (fridge served / food safe USDA / CDC)",
                  box=box.SIMPLE_HEAD, padding=(0, 1), collapse_padding=True, pad_edge=False)
    for col in ("size", "cost\n$", "ctrl", "starts\nerr/unk", "resilience h\nmin/mean/max",
                *(f"{h} h\nfridge/USDA/CDC" for h in shown)):
        table.add_column(col, justify="right", no_wrap=True)
    at = {(c["size"], c["controller"], c["duration_h"]): c for c in summary["curves"]}
    for e in summary["resilience"]:
        cells = []
        for h in shown:
            c = at.get((e["size"], e["controller"], h))
            cells.append("-" if c is None else "/".join(
                _pct(c[m]) for m in ("p_fridge_served", "p_food_safe_usda", "p_food_safe_cdc")))
        table.add_row(e["size"], f"{e['cost_usd']:.0f}", e["controller"],
                      f"{e['n_starts']} {e['errors']}/{e['unknown']}",
                      "/".join(_hours(e[k]) for k in ("resilience_h_min", "resilience_h_mean",
                                                       "resilience_h_max")), *cells)
    out_console.print(table)
    for e in summary.get("size_order", []):
        if e["starts_worse"]:
            out_console.print(
                f"{e['larger']} survived less than {e['smaller']} ({e['controller']}, "
                f"{e['time']}): {e['starts_worse']} of {e['starts']} starts, at worst "
                f"{e['worst_shortfall_h']:.1f} h less from {e['worst_start'][:16]}")
    print_cheapest(summary.get("cheapest"), failed="tasks", runners_up=False)


@app.command("survival")
@interruptible
def survival(
    out: Annotated[Path, typer.Option(help="results folder")] = Path("results/survival"),
    start_every_h: Annotated[int, typer.Option(
        min=1, max=8760, help="hours between outage starts, from 1 January 00:00 (local)")
    ] = 24,
    max_days: Annotated[float | None, typer.Option(
        max=366, help="length of every run, the longest outage, in days: a whole number of "
                      "hours (default 7; --quick: 1)")] = None,
    sizes: Annotated[str, typer.Option(
        help="paper sizes, e.g. A,C,F (default A-F; --quick: A)")] = "",
    panels: Annotated[str, typer.Option(
        help="panel counts, e.g. 2:6 (with --strings: every combination, named p3s1)")] = "",
    strings: Annotated[str, typer.Option(help="battery string counts, e.g. 1:3")] = "",
    controllers: Annotated[str, typer.Option(help="controller variants")] = "baseline,mpc",
    workers: WorkersOpt = CPUS,
    scheduler: SchedulerOpt = None,
    cheapest: Annotated[str | None, typer.Option(
        help='target, e.g. "p_food_safe_usda@72h>=0.95" (p_fridge_served, p_food_safe_usda, '
             "p_food_safe_cdc @ a duration in h or d, a share in [0, 1])")] = None,
    controller: Annotated[str, typer.Option(help="the controller --cheapest is for")] = "mpc",
    quick: Annotated[bool, typer.Option(
        "--quick", help=f"the first {QUICK_STARTS} starts, 1 day, system A (for a test: "
                        "seconds)")] = False,
    batch: BatchOpt = 50,
    flush_s: FlushOpt = 5.0,
    retry_errors: RetryOpt = False,
    config: ConfigOpt = None,
) -> None:
    """Will the food survive? Survival curves over every outage start of the year.

    Outages starting every H hours, each run D days: the share of starts with the fridge
    served and the food safe (USDA, CDC) by outage length, REopt's resilience hours, and
    the cheapest size meeting a target; on Dask. Interrupted (SIGINT, SIGTERM), it keeps
    what is done and exits with 130 or 143; rerun the same command to resume."""
    from resilient_hems.studies.engine import Engine
    from resilient_hems.studies.resilience_results import TargetError
    from resilient_hems.studies.survival import (
        RESULTS,
        STORE,
        SurvivalSpec,
        parse_survival_target,
        run_survival,
    )

    with user_errors(out):
        names = controller_names(controllers)
        days = max_days if max_days is not None else (1.0 if quick else 7.0)
        if not 24 * days >= 1:
            raise UserError(f"--max-days {days:g}: shorter than 1 h; the curves start at 1 h")
        if abs(24 * days - round(24 * days)) > 1e-9:
            raise UserError(f"--max-days {days:g}: not a whole number of hours "
                            f"({24 * days:g} h); the curves are on whole hours")
        target = None
        if cheapest is not None:
            try:
                target = parse_survival_target(cheapest, max_h=round(24 * days))
            except TargetError as err:
                raise UserError(f"--cheapest: {err}") from None
            target_controller(controller, names)
        grid = (parse_sizes(sizes, panels, strings) if sizes or panels or strings or not quick
                else (PAPER_SIZES["A"],))
        base = load_config(config)
        note_overrides(base, names)
        for size in grid:  # one message now rather than a failed task per start
            size.apply(base)
        try:
            spec = SurvivalSpec(base, grid, names, days, start_every_h,
                                QUICK_STARTS if quick else None)
        except ValueError as err:
            raise UserError(str(err)) from None
        engine = Engine(workers, scheduler, batch, flush_s, retry_errors)
        t0 = time.perf_counter()
        result = run_study(lambda progress: run_survival(
            spec, out, engine, progress, target=target, target_controller=controller,
            notes=note), "outages")
        print_survival(result.summary)
        said_done(result, out, f"{STORE}, {RESULTS}, "
                  f"{', '.join(result.summary['study'].get('figures', []))}", t0)
