"""The ``hems`` command line: thin wrappers that parse, call a study, and print.

User mistakes (bad configuration, bad weather file, bad option) end with one message on
stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import os
import sys
import time
import tomllib
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.table import Table

from resilient_hems.cli import resilience, serve, sizing, study, survival
from resilient_hems.cli.common import (
    ConfigOpt,
    UserError,
    note,
    note_overrides,
    out_console,
    progress_bars,
    user_errors,
)
from resilient_hems.config import ScenarioConfig, load_config, to_toml
from resilient_hems.control.factory import REPRODUCTION, VARIANTS, variant
from resilient_hems.results import check_output_file

if TYPE_CHECKING:
    from resilient_hems.studies.scenario import Sections

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__.splitlines()[0])
config_app = typer.Typer(no_args_is_help=True, help="Inspect the configuration.")
app.add_typer(config_app, name="config")
app.add_typer(resilience.app)
app.add_typer(survival.app)
app.add_typer(sizing.app)
app.add_typer(study.app, name="study")
app.add_typer(serve.app)


@config_app.command("show")
def config_show(config: ConfigOpt = None) -> None:
    """Print the scenario (default: the paper's base case) as TOML."""
    with user_errors():
        sys.stdout.write(to_toml(load_config(config)))


def print_table(summary: dict[str, Any], cfg: ScenarioConfig) -> None:
    from resilient_hems.report.tables import results_rows
    from resilient_hems.studies.reproduce import PAPER_TABLE, is_paper_week

    runs = {k: v for k, v in summary.items() if k != "paper"}
    paper = is_paper_week(cfg)
    sim = cfg.simulation
    title = ("Irma week, system A: ours (paper Table I)" if paper else
             f"{sim.start.isoformat()}, {sim.days:g} days, {cfg.pv.n_panels} panels, "
             f"{cfg.battery.capacity_wh:g} Wh")
    cols, rows = results_rows(runs, PAPER_TABLE if paper else None)
    table = Table(title=title)
    for col in cols:
        table.add_column(col, justify="right")
    for row in rows:
        table.add_row(*row)
    out_console.print(table)


@app.command()
def reproduce(
    out: Annotated[Path, typer.Option(help="results folder")] = Path("results/reproduce"),
    config: ConfigOpt = None,
    workers: Annotated[int, typer.Option(min=1, help="runs in parallel")] = min(
        2, os.cpu_count() or 1
    ),
) -> None:
    """Run the paper's Irma week with both controllers; print the table, write results."""
    from resilient_hems.studies.reproduce import reproduce as run

    with user_errors():
        cfg = load_config(config)
        note_overrides(cfg, REPRODUCTION)
        t0 = time.perf_counter()
        with progress_bars() as bars:
            summary = run(cfg, out, progress=bars, workers=workers, notes=note)
        print_table(summary, cfg)
        out_console.print(
            f"wrote {out}/ (summary.json, timeseries_*.csv, fig*.png) "
            f"in {time.perf_counter() - t0:.1f} s"
        )


def parse_inject(text: str) -> dict[str, Any]:
    """``"solver_failure_rate=0.1,seed=3"`` -> {"solver_failure_rate": 0.1, "seed": 3}: each
    value is read as a TOML value, so it reaches validation with its type."""
    out: dict[str, Any] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, value = (p.strip() for p in item.partition("="))
        if not sep or not key or not value:
            raise UserError(f"--inject: {item!r} is not of the form name=value")
        if key in out:
            raise UserError(f"--inject: {key} is given twice")
        try:
            out[key] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            raise UserError(f"--inject: {key} = {value!r} is not a number") from None
    return out


def command_line_layer(inject: str, fill: bool, weather: Path | None
                       ) -> list[tuple[str, Sections]]:
    """The command line's fault, gap-filling and weather options as a layer of the
    scenario (``studies.scenario.resolve_scenario``; none when none is given)."""
    sections: dict[str, dict[str, Any]] = {}
    if faults := parse_inject(inject):
        sections["faults"] = faults
    if fill:
        sections["weather"] = {"fill_gaps": True}
    if weather is not None:
        sections.setdefault("weather", {})["path"] = str(weather)
    return [("the command line", sections)] if sections else []


CONTROLLER_HELP = (f"a controller variant: {', '.join(VARIANTS)} (the registry in "
                   "control/factory.py says what each is)")
"""``--controller``'s help: every registered variant, from the registry."""


@app.command()
def simulate(
    config: ConfigOpt = None,
    controller: Annotated[str, typer.Option(help=CONTROLLER_HELP)] = "mpc",
    out: Annotated[Path, typer.Option(help="results folder")] = Path("results/simulate"),
    inject: Annotated[
        str, typer.Option(help="faults, e.g. solver_failure_rate=0.1,sensor_dropout_rate=0.05 "
                          "(names: hems config show, section faults)")
    ] = "",
    fill: Annotated[bool, typer.Option("--fill", help="interpolate weather gaps")] = False,
    weather: Annotated[Path | None, typer.Option(help="weather CSV / NSRDB file")] = None,
) -> None:
    """Run one scenario with one controller; write its time series and metrics."""
    from resilient_hems.studies.reproduce import reproduce
    from resilient_hems.studies.scenario import with_options

    with user_errors():
        try:
            variant(controller)
        except ValueError as err:
            raise UserError(f"--controller: {err}") from None
        loaded = load_config(config)
        options = command_line_layer(inject, fill, weather)
        note_overrides(loaded, [controller], options)
        with progress_bars() as bars:
            summary = reproduce(loaded, out, (controller,), bars, notes=note, options=options)
        print_table(summary, with_options(loaded, options))
        out_console.print(f"wrote {out}/")


@app.command()
def bench(
    days: Annotated[
        int, typer.Option(min=1, max=366, help="days of the cases: 7 (Irma week) or 1")
    ] = 7,
    json_path: Annotated[
        Path | None, typer.Option("--json", help="write every result, commit, machine, versions")
    ] = None,
    cases: Annotated[
        str,
        typer.Option(help="comma list of mpc, mpc_paper, baseline, quality, pulp_highs, pulp_cbc "
                     "(default: all of them), and mpc_hybrid (only when named)"),
    ] = "",
    sample_every: Annotated[
        int | None, typer.Option(min=1, help="steps between the horizons solved by (b) and (c)")
    ] = None,
    limit_s: Annotated[
        float | None, typer.Option(min=0.01, help="per-solve time limit of (b) and (c) [s]")
    ] = None,
    check_every: Annotated[
        int | None, typer.Option(min=1, help="steps between the mpc loop's solves checked "
                                 "against the 4x finer DP grid (default: every solve)")
    ] = None,
    certify_s: Annotated[
        float | None, typer.Option(min=0.01, help="also prove each checked solve: HiGHS's dual "
                                   "bound in this time limit per solve [s] (default: off)")
    ] = None,
    jobs: Annotated[
        int, typer.Option(min=1, help="worker processes of the every-solve check")
    ] = 1,
    quick: Annotated[
        bool, typer.Option("--quick", help="for CI: 1 day, few samples, short limits")
    ] = False,
    config: ConfigOpt = None,
) -> None:
    """Benchmark the MPC: solve times, optimality, memory, PuLP + HiGHS / CBC side by side."""
    from resilient_hems.results import write_json
    from resilient_hems.studies.bench import (
        BenchOptions,
        parse_cases,
        quick_options,
        run_bench,
        tables,
    )

    with user_errors():
        try:
            chosen: dict[str, Any] = {"cases": parse_cases(cases)}
            if sample_every is not None:
                chosen["sample_every"] = sample_every
            if limit_s is not None:
                chosen["limit_s"] = limit_s
            if check_every is not None:
                chosen["check_every"] = check_every
            if certify_s is not None:
                chosen["certify_limit_s"] = certify_s
            chosen["check_jobs"] = jobs
            opts = quick_options(**chosen) if quick else BenchOptions(days=days, **chosen)
        except ValueError as err:
            raise UserError(str(err)) from None
        cfg = load_config(config)
        with progress_bars() as bars:
            checkpoint = None
            if json_path is not None:
                check_output_file(json_path)
                checkpoint = partial(write_json, json_path)  # "complete": false until the end
            result = run_bench(opts, cfg, progress=bars, checkpoint=checkpoint)
        for title, columns, rows in tables(result):
            table = Table(title=title)
            for i, col in enumerate(columns):
                table.add_column(col, justify="left" if i < 2 else "right", overflow="fold")
            for row in rows:
                table.add_row(*row)
            out_console.print(table)
        if json_path is not None:
            write_json(json_path, result)
            out_console.print(f"wrote {json_path} in {result['bench_wall_s']:.0f} s")


@app.command()
def kernels() -> None:
    """Show which of the MPC's compiled kernels run, where they are, and why.

    The C extension built with the package, or numba's JIT (and the reason)."""
    from resilient_hems.control.mpc.dp.passes import compiled

    with user_errors():
        report = compiled().report()
    where = report["path"] or "numba's cache (NUMBA_CACHE_DIR, or beside control/mpc/dp/kernels.py)"
    for line in (f"kernels: {report['detail']}", f"module: {where}",
                 f"entry points: {', '.join(report['entry_points'])}"):
        out_console.print(line, highlight=False, soft_wrap=True)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
