"""``hems resilience``: every outage start in a year, for a grid of sizes and controllers,
and the cheapest size meeting a target (``studies.resilience``).

Interrupted by SIGINT (Ctrl-C, to the process or its whole group) or SIGTERM, the command
writes the rows it holds, closes its cluster, prints one line, "interrupted: N of M tasks
stored; rerun the same command to resume", and exits with the shell's code for the signal,
128 + its number: 130 for SIGINT, 143 for SIGTERM (a further signal while it closes is
ignored: closing takes a few seconds)."""

from __future__ import annotations

import functools
import re
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich import box
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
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
    err_console,
    log_progress,
    note,
    note_overrides,
    out_console,
    target_controller,
    user_errors,
)
from resilient_hems.config import load_config
from resilient_hems.interrupts import interrupt_pending, interrupts
from resilient_hems.systems import PAPER_SIZES, System

app = typer.Typer(add_completion=False)

_RANGE_RE = re.compile(r"\s*(\d+)\s*(?::\s*(\d+)\s*)?")


def parse_range(text: str, option: str) -> list[int]:
    """``"2:6"`` -> [2, 3, 4, 5, 6] (both ends included), ``"4"`` -> [4], and comma lists of
    those (``"2,4:5"``); a UserError naming ``option`` otherwise."""
    values: list[int] = []
    for item in text.split(","):
        m = _RANGE_RE.fullmatch(item)
        if m is None:
            raise UserError(f"{option} {text!r}: {item.strip()!r} is not N or FIRST:LAST "
                            "(whole numbers, e.g. 2:6)")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo:
            raise UserError(f"{option} {text!r}: {lo}:{hi} is empty (FIRST above LAST)")
        values += [v for v in range(lo, hi + 1) if v not in values]
    return values


def parse_sizes(sizes: str, panels: str, strings: str) -> tuple[System, ...]:
    """The sizes of ``--sizes`` (names of the paper's A-F), or every combination of
    ``--panels`` and ``--strings`` named ``p{panels}s{strings}``; default A-F."""
    if (panels or strings) and sizes:
        raise UserError("give either --sizes or --panels with --strings, not both")
    if panels or strings:
        if not (panels and strings):
            raise UserError("--panels and --strings go together (e.g. --panels 2:6 "
                            "--strings 1:3)")
        return tuple(System(f"p{p}s{s}", p, s) for p in parse_range(panels, "--panels")
                     for s in parse_range(strings, "--strings"))
    if not sizes:
        return tuple(PAPER_SIZES.values())
    names = [n.strip() for n in sizes.split(",") if n.strip()]
    unknown = [n for n in names if n not in PAPER_SIZES]
    if unknown or not names:
        raise UserError(f"--sizes {sizes!r}: unknown size(s) {', '.join(unknown) or '(none)'}; "
                        f"choose from {', '.join(PAPER_SIZES)} or use --panels and --strings")
    if len(set(names)) != len(names):
        raise UserError(f"--sizes {sizes!r}: a size is named twice")
    return tuple(PAPER_SIZES[n] for n in names)


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"

def print_cheapest(answer: dict[str, Any] | None, failed: str,
                   runners_up: bool = True) -> None:
    """A study's cheapest-size answer (``resilience_results.cheapest_answer``; None: no
    target asked for): per controller the size, or the best on the grid; the sizes left out
    for their ``failed`` tasks (the study's word for them); with ``runners_up``, the next
    cheapest sizes meeting the target; the cost saved against the reference."""
    if answer is None:
        return
    metric = answer["metric"]
    out_console.print(f"cheapest size meeting {answer['target']}:")
    for controller, a in answer["answers"].items():
        if a["size"] is None:
            best = a.get("best_on_grid")
            text = "none on the grid" + (
                f" (best: {best['size']}, ${best['cost_usd']:.0f}, {metric} = "
                f"{best[metric]:.3f})" if best else "")
        else:
            ups = ", ".join(f"{r['size']} ${r['cost_usd']:.0f} ({r[metric]:.3f})"
                            for r in a["runners_up"]) if runners_up else ""
            text = (f"{a['size']} at ${a['cost_usd']:.0f} ({metric} = {a[metric]:.3f})"
                    + (f"; runners-up: {ups}" if ups else ""))
        if a["sizes_with_errors"]:
            text += f"; not considered (failed {failed}): {', '.join(a['sizes_with_errors'])}"
        out_console.print(f"  {controller:>10}: {text}")
    if answer.get("cost_saved_usd") is not None:
        out_console.print(f"  cost saved by {answer['controller']} against "
                          f"{answer['reference']}: ${answer['cost_saved_usd']:.0f}")
    elif answer.get("cost_saved_more_than_usd") is not None:
        out_console.print(f"  cost saved by {answer['controller']} against "
                          f"{answer['reference']}: more than "
                          f"${answer['cost_saved_more_than_usd']:.0f}")


def print_summary(summary: dict[str, Any]) -> None:
    """The per-size table and, if asked, the cheapest sizes."""
    study = summary["study"]
    table = Table(title=f"{study['windows']} outages of {study['days']:g} d, every "
                        f"{study['every_days']} d from {study['first_start'][:10]}: share of "
                        "windows served (fridge), food safe (USDA, CDC); hours not served and "
                        "in violation per day, secondary not served; the worst window",
                  box=box.SIMPLE_HEAD, padding=(0, 1), collapse_padding=True,
                  pad_edge=False)
    for col in ("size", "cost\n$", "ctrl", "ok/\nerror", "fridge\nok",
                f"<={study['tolerance_h']:g}\nh/d", "USDA", "CDC",
                "not served h/d\np50/p90/max", "violation\nh/d p90/max",
                "second.\n% p50/max", "worst\nstart"):
        table.add_column(col, justify="right", no_wrap=True)
    for e in summary["sizes"]:
        w = e.get("worst")
        dist = ("-" if w is None else
                f"{e['fridge_not_served_h_per_day_median']:.2f}/"
                f"{e['fridge_not_served_h_per_day_p90']:.2f}/"
                f"{e['fridge_not_served_h_per_day_max']:.2f}")
        table.add_row(
            e["size"], f"{e['cost_usd']:.0f}", e["controller"], f"{e['ok']}/{e['errors']}",
            _pct(e["fridge_ok"]), _pct(e["fridge_ok_tol"]), _pct(e["food_ok_usda"]),
            _pct(e["food_ok_cdc"]), dist,
            "-" if w is None else (f"{e['fridge_violation_h_per_day_p90']:.2f}/"
                                   f"{e['fridge_violation_h_per_day_max']:.2f}"),
            "-" if w is None else (f"{e['secondary_not_served_pct_median']:.0f}/"
                                   f"{e['secondary_not_served_pct_max']:.0f}"),
            "-" if w is None else w["start"][:10],
        )
    out_console.print(table)
    print_cheapest(summary.get("cheapest"), failed="windows")


@contextmanager
def task_progress(name: str) -> Iterator[Callable[[int, int], None]]:
    """A progress callback for a study's tasks: a bar with the time left in a terminal
    (tasks found done on disk are kept out of the speed), plain lines in a log."""
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(),
                  console=err_console, disable=not err_console.is_terminal) as bars:
        bar = bars.add_task(name, total=None)
        started = False
        log = None if err_console.is_terminal else log_progress(name)

        def progress(done: int, total: int) -> None:
            nonlocal started
            if log is not None:
                log(done, total)
                return
            if not started:
                bars.reset(bar, total=total, completed=done)
                started = True
            bars.update(bar, completed=done)

        yield progress


def run_study(run: Callable[[Callable[[int, int], None]], Any], name: str = "runs") -> Any:
    """``run(progress)`` with a progress bar of its tasks (``name``); a study folder in use
    by another run or a scheduler that cannot be used is a user's error (one line)."""
    from resilient_hems.studies.engine import SchedulerError
    from resilient_hems.studies.store import StudyLocked

    with task_progress(name) as progress:
        try:
            return run(progress)
        except (StudyLocked, SchedulerError) as err:
            raise UserError(str(err)) from None


def said_done(result: Any, out: Path, files: str, t0: float) -> None:
    """The study's last line: tasks run and found done, ok and failed, what it wrote."""
    study = result.summary["study"]
    out_console.print(
        f"{result.computed} task(s) run, {result.skipped} found done; {study['tasks_ok']} ok, "
        f"{study['tasks_error']} failed; wrote {out}/ ({files}) in "
        f"{time.perf_counter() - t0:.1f} s")


def interruptible(command: Callable[..., None]) -> Callable[..., None]:
    """``command`` ending on SIGINT or SIGTERM with one line, "interrupted: N of M tasks
    stored; rerun the same command to resume" (from ``StudyInterrupted``), and exit code
    128 + the signal's number."""

    @functools.wraps(command)
    def run(*args: Any, **kwargs: Any) -> None:
        with interrupts() as signum:
            try:
                command(*args, **kwargs)
            except KeyboardInterrupt as err:
                total, stored = getattr(err, "total", None), getattr(err, "stored", None)
                done = ("before the study's tasks were listed" if total is None else
                        f"{stored} of {total} tasks stored")
                err_console.print(f"[bold yellow]interrupted:[/] {done}; rerun the same "
                                  "command to resume", highlight=False)
                raise typer.Exit(128 + signum()) from None
            if interrupt_pending():  # one a finaliser swallowed after the study's loops
                err_console.print("[bold yellow]interrupted:[/] after the study had written "
                                  "its results; they are complete", highlight=False)
                raise typer.Exit(128 + signum())

    return run


@app.command("resilience")
@interruptible
def resilience(
    out: Annotated[Path, typer.Option(help="results folder")] = Path("results/resilience"),
    days: Annotated[float, typer.Option(min=0.01, max=366, help="outage length [d]")] = 7.0,
    every_days: Annotated[int, typer.Option(
        min=1, max=365, help="days between outage starts (1: every day of the year)")] = 1,
    sizes: Annotated[str, typer.Option(help="paper sizes, e.g. A,C,F (default A-F)")] = "",
    panels: Annotated[str, typer.Option(
        help="panel counts, e.g. 2:6 (with --strings: every combination, named p3s1)")] = "",
    strings: Annotated[str, typer.Option(help="battery string counts, e.g. 1:3")] = "",
    controllers: Annotated[str, typer.Option(help="controller variants")] = "baseline,mpc",
    tolerance_h: Annotated[float, typer.Option(
        min=0, max=24, help="a window within tolerance has at most this not served [h/day]")
    ] = 0.25,
    workers: WorkersOpt = CPUS,
    scheduler: SchedulerOpt = None,
    cheapest: Annotated[str | None, typer.Option(
        help='target, e.g. "fridge_ok>=0.95" (fridge_ok, fridge_ok_tol, food_ok_usda, '
             "food_ok_cdc: shares in [0, 1])")] = None,
    controller: Annotated[str, typer.Option(help="the controller --cheapest is for")] = "mpc",
    batch: BatchOpt = 50,
    flush_s: FlushOpt = 5.0,
    retry_errors: RetryOpt = False,
    config: ConfigOpt = None,
) -> None:
    """Outages from every (k-th) day of the year for a grid of sizes, on Dask.

    The share of windows each size rides through, and the cheapest size meeting a target.
    Interrupted (SIGINT, SIGTERM), it keeps what is done and exits with 130 or 143; rerun
    the same command to resume."""
    from resilient_hems.studies.resilience import (
        Engine,
        ResilienceSpec,
        run_resilience,
    )
    from resilient_hems.studies.resilience_results import TargetError, parse_target

    with user_errors(out):
        names = controller_names(controllers)
        target = None
        if cheapest is not None:
            try:
                target = parse_target(cheapest)
            except TargetError as err:
                raise UserError(f"--cheapest: {err}") from None
            target_controller(controller, names)
        grid = parse_sizes(sizes, panels, strings)
        base = load_config(config)
        note_overrides(base, names)
        for size in grid:  # one message now rather than a failed task per window
            size.apply(base)
        spec = ResilienceSpec(base, grid, names, days, every_days, tolerance_h)
        engine = Engine(workers, scheduler, batch, flush_s, retry_errors)
        t0 = time.perf_counter()
        result = run_study(lambda progress: run_resilience(
            spec, out, engine, progress, target=target, target_controller=controller,
            notes=note), "windows")
        print_summary(result.summary)
        said_done(result, out, "windows.parquet, summary.json, resiliency_vs_cost.png, "
                  "served_by_month.png", t0)
