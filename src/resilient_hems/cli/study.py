"""``hems study``: studies beyond the paper. ``hems study forecast-error``: the controllers
with forecasts of known error, on the Irma week and a sample of the year
(``studies.forecast_error``).

Interrupted by SIGINT (Ctrl-C) or SIGTERM, a study writes the rows it holds, closes its
cluster, prints "interrupted: N of M tasks stored; rerun the same command to resume" and
exits with 128 + the signal's number (``cli.resilience.interruptible``); rerun, it computes
only what is not on disk.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich import box
from rich.markup import escape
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
    user_errors,
)
from resilient_hems.cli.resilience import interruptible, run_study, said_done
from resilient_hems.config import ScenarioConfig, load_config
from resilient_hems.report.tables import share_cell, spread_cell

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Studies beyond the paper (forecast errors, sensing).")


def _num(x: float | None, fmt: str = ".2f") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def _note_set_by_study(base: ScenarioConfig, section: str, fields: set[str], per: str
                       ) -> None:
    """Say which of ``section``'s ``fields`` the user's configuration sets although the
    study sets them itself for each ``per`` (task, run)."""
    given = sorted(getattr(base, section).model_fields_set & fields)
    if given:
        note(f"the study sets {section}.{f', {section}.'.join(given)} itself, for each "
             f"{per}; the configuration's values of them are not used")


def print_forecast_error(summary: dict[str, Any]) -> None:
    """The summary: one line per (window, forecaster, error, controller), mean (min–max)
    over seeds and windows."""
    table = Table(title=escape("Forecast errors: mean (min–max) over seeds and windows; PV "
                               "error at 24 h lead, nominal and measured [% of the true PV's "
                               "RMS]"),
                  box=box.SIMPLE_HEAD, padding=(0, 1), collapse_padding=True, pad_edge=False)
    for col in ("window", "forecaster", "error\n%", "ctrl", "runs\nok/err",
                "measured\nerror %", "violation\nh/d", "not served\nh/d", "second.\n%",
                "USDA\nsafe", "CDC\nsafe"):
        table.add_column(col, justify="right", no_wrap=True)
    for e in summary["summary"]:
        table.add_row(
            e["window"], e["forecaster"], _num(e["error_pct"], "g"), e["controller"],
            f"{e['ok']}/{e['errors']}", spread_cell(e, "pv_error_measured_pct", ".0f"),
            spread_cell(e, "fridge_violation_h_per_day"),
            spread_cell(e, "fridge_not_served_h_per_day"),
            spread_cell(e, "secondary_not_served_pct", ".1f"), share_cell(e, "food_safe_usda"),
            share_cell(e, "food_safe_cdc"),
        )
    out_console.print(table)


@app.command("forecast-error")
@interruptible
def forecast_error(
    out: Annotated[Path, typer.Option(help="results folder")] = Path("results/forecast_error"),
    quick: Annotated[bool, typer.Option(
        "--quick", help="the Irma week's first day, perfect and noisy at 0 and 30 %, seed 0, "
                        "with each controller (a minute or so)")] = False,
    workers: WorkersOpt = CPUS,
    scheduler: SchedulerOpt = None,
    batch: BatchOpt = 50,
    flush_s: FlushOpt = 5.0,
    retry_errors: RetryOpt = False,
    controllers: Annotated[str, typer.Option(
        help="controller variants (mpc_robust: the MPC's robust option)")
    ] = "baseline,mpc,mpc_robust",
    every_days: Annotated[int | None, typer.Option(
        min=1, max=365, help="days between the year's 7-day windows (default: the study's, "
                             "every 56th day)")] = None,
    config: ConfigOpt = None,
) -> None:
    """Sensitivity to forecast errors: perfect, persistence, clear-sky and noisy forecasts.

    The noisy PV forecast at 0-50 % error (5 seeds), persistence and clear sky, with the
    baseline, the MPC and its robust option, on the Irma week and 7-day windows from every
    56th day of the year, on Dask.
    Interrupted (SIGINT, SIGTERM), it keeps what is done and exits with 130 or 143; rerun
    the same command to resume."""
    from resilient_hems.studies.engine import Engine
    from resilient_hems.studies.forecast_error import (
        RESULTS,
        STORE,
        YEAR_EVERY_DAYS,
        ForecastErrorSpec,
        run_forecast_error,
    )

    with user_errors(out):
        names = controller_names(controllers)
        base = load_config(config)
        note_overrides(base, names)
        _note_set_by_study(base, "forecast", {"kind", "persistence", "pv_error_pct", "seed"},
                           "task")
        try:
            spec = (ForecastErrorSpec.quick(base, names) if quick else
                    ForecastErrorSpec(base, controllers=names, year_every_days=every_days
                                      or YEAR_EVERY_DAYS))
        except ValueError as err:
            raise UserError(f"--controllers: {err}") from None
        engine = Engine(workers, scheduler, batch, flush_s, retry_errors)
        t0 = time.perf_counter()
        result = run_study(lambda progress: run_forecast_error(spec, out, engine, progress,
                                                               notes=note))
        print_forecast_error(result.summary)
        said_done(result, out, f"{STORE}, {RESULTS}, {len(result.summary['study']['figures'])} "
                  "figures forecast_error_*.png", t0)


@app.command("sensing")
@interruptible
def sensing(
    out: Annotated[Path, typer.Option(help="results folder")] = Path("results/sensing"),
    quick: Annotated[bool, typer.Option(
        "--quick", help="the Irma week's first day, exact, noisy and noisy+kalman, seed 0 "
                        "(a minute or so)")] = False,
    seeds: Annotated[int, typer.Option(
        min=1, max=100, help="seeds of the door openings and the sensor faults")] = 3,
    controllers: Annotated[str, typer.Option(help="controller variants")] = "baseline,mpc",
    workers: WorkersOpt = CPUS,
    scheduler: SchedulerOpt = None,
    batch: BatchOpt = 50,
    flush_s: FlushOpt = 5.0,
    retry_errors: RetryOpt = False,
    config: ConfigOpt = None,
) -> None:
    """Less sensing: which sensor is worth buying.

    Noisy, missing and frozen readings with and without a Kalman filter, no fridge
    thermometer, no battery gauge (coulomb counting), coarser control steps; both
    controllers on the Irma week, with the family opening the fridge 20 times a day.
    Interrupted (SIGINT, SIGTERM), it keeps what is done and exits with 130 or 143; rerun
    the same command to resume."""
    from resilient_hems.studies.engine import Engine
    from resilient_hems.studies.sensing import (
        RESULTS,
        STORE,
        TABLE,
        TABLE_COLUMNS,
        SensingSpec,
        run_sensing,
        table_rows,
    )

    with user_errors(out):
        names = controller_names(controllers)
        base = load_config(config)
        note_overrides(base, names)
        try:
            spec = (SensingSpec.quick(base, names) if quick else
                    SensingSpec(base, controllers=names, seeds=tuple(range(seeds))))
        except ValueError as err:
            raise UserError(f"--controllers: {err}") from None
        engine = Engine(workers, scheduler, batch, flush_s, retry_errors)
        t0 = time.perf_counter()
        result = run_study(lambda progress: run_sensing(spec, out, engine, progress,
                                                        notes=note))
        table = Table(title="Sensing: mean (min-max) over the seeds", box=box.SIMPLE_HEAD,
                      padding=(0, 1), collapse_padding=True, pad_edge=False)
        for col in TABLE_COLUMNS:
            table.add_column(col, justify="right")
        for cells in table_rows(result.summary["summary"]):
            table.add_row(*map(escape, cells))
        out_console.print(table)
        said_done(result, out, f"{STORE}, {RESULTS}, {TABLE}", t0)


@app.command("warning")
def warning(
    out: Annotated[Path, typer.Option(help="results folder")] = Path("results/warning"),
    quick: Annotated[bool, typer.Option(
        "--quick", help="the outage's first day, 0 and 12 h of warning (a few seconds)")
    ] = False,
    controllers: Annotated[str, typer.Option(help="controller variants")] = "baseline,mpc",
    config: ConfigOpt = None,
) -> None:
    """What a storm warning buys: the Irma week's outage with 0, 3, 12 and 24 h of warning.

    The grid goes down at the paper's week's start (2017-09-11 00:00-05:00); each run
    starts at the warning with the battery at 50 %, the controller told of the outage (a
    storm watch) or not (normal mode until the grid goes). Metrics over the outage's week.
    Rows are appended to DIR/warning_rows.jsonl as each run ends; rerun the same command
    to resume."""
    from resilient_hems.studies.warning import (
        RESULTS,
        ROWS,
        TABLE,
        TABLE_COLUMNS,
        WarningSpec,
        run_warning,
        table_cells,
    )

    with user_errors(out):
        names = controller_names(controllers)
        base = load_config(config)
        note_overrides(base, names)
        _note_set_by_study(base, "grid", {"outage_start", "warning_h"}, "run")
        try:
            spec = (WarningSpec.quick(base, names) if quick else
                    WarningSpec(base, controllers=names))
        except ValueError as err:
            raise UserError(f"--controllers: {err}") from None
        t0 = time.perf_counter()
        summary = run_warning(spec, out, notes=note)
        table = Table(title="What a storm warning buys: the outage's week (from 2017-09-11 "
                            "00:00-05:00), from a battery at 50 % at the warning",
                      box=box.SIMPLE_HEAD, padding=(0, 1), collapse_padding=True,
                      pad_edge=False)
        for col in TABLE_COLUMNS:
            table.add_column(col, justify="right")
        for row in summary["rows"]:
            table.add_row(*map(escape, table_cells(row)))
        out_console.print(table)
        note(f"{len(summary['rows'])} runs in {time.perf_counter() - t0:.0f} s; {out / ROWS}, "
             f"{out / RESULTS}, {out / TABLE}")
