"""What every ``hems`` command shares: one-line user errors (exit code 2, never a
traceback; a full, over-quota or read-only disk is one too), warnings shown as one line,
progress bars, the consoles and the --config option."""

from __future__ import annotations

import math
import os
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from resilient_hems.config import ConfigError, ScenarioConfig

if TYPE_CHECKING:
    from resilient_hems.studies.scenario import Sections

PIPE_WIDTH = 10_000
"""Columns of standard output when it is not a terminal: a pipe or a log would get 80 by
default, and rich would wrap or cut a table's headers to fit ("seconda…"); no table is this
wide, so each is printed whole, one row a line."""

# in a terminal rich fits both to its width; in a pipe or a log a table is printed whole and
# a message (error:, warning:, note:) stays on one line, its path unbroken
out_console = Console() if Console().is_terminal else Console(width=PIPE_WIDTH)
err_console = Console(stderr=True, soft_wrap=not Console(stderr=True).is_terminal)


class UserError(Exception):
    """A mistake in the user's input: reported in one line, exit code 2."""


@contextmanager
def user_errors(out: Path | None = None) -> Iterator[None]:
    """Report a user's mistake, or a destination that cannot take the results (disk full,
    over quota, file too large, read-only: ``results.WRITE_FAILURES``, wherever it is met,
    named by the file it carries, else by ``out``: the command's results folder), in one
    line with exit code 2."""
    from resilient_hems.native import KernelBuildError
    from resilient_hems.results import OutputError, write_failure
    from resilient_hems.weather import WeatherError

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        err_console.print(f"[bold yellow]warning:[/] {message}", highlight=False)

    shown, warnings.showwarning = warnings.showwarning, show
    try:
        yield
    except (ConfigError, WeatherError, OutputError, UserError, KernelBuildError) as err:
        err_console.print(f"[bold red]error:[/] {err}", highlight=False)
        raise typer.Exit(2) from None
    except OSError as err:
        failure = write_failure(err, out if err.filename is None else err.filename)
        if failure is None:
            raise
        err_console.print(f"[bold red]error:[/] {failure}", highlight=False)
        raise typer.Exit(2) from None
    finally:
        warnings.showwarning = shown


CPUS = os.cpu_count() or 1
"""The default number of a study's local workers."""

WorkersOpt = Annotated[int, typer.Option(
    min=0, help="local worker processes (0: run in this process)")]
SchedulerOpt = Annotated[str | None, typer.Option(
    help="address of an existing Dask scheduler (tcp://HOST:PORT), used as it is; one that "
         "does not answer within 5 s is an error")]
BatchOpt = Annotated[int, typer.Option(min=1, help="rows per Parquet part")]
FlushOpt = Annotated[float, typer.Option(
    min=0.05, help="longest time a finished row waits to be written [s]")]
RetryOpt = Annotated[bool, typer.Option(
    "--retry-errors", help="rerun the tasks recorded as failed")]
"""The options of a study on the task engine (``studies.engine.Engine``)."""


def controller_names(text: str) -> tuple[str, ...]:
    """``--controllers``' comma list, each name once, in order; a :class:`UserError` naming
    the unknown ones (or their absence) and the registered variants."""
    from resilient_hems.control.factory import VARIANTS

    names = tuple(dict.fromkeys(c.strip() for c in text.split(",") if c.strip()))
    bad = [c for c in names if c not in VARIANTS]
    if bad or not names:
        raise UserError(f"--controllers {text!r}: unknown {', '.join(bad) or '(none)'}; "
                        f"choose from {', '.join(VARIANTS)}")
    return names


def target_controller(controller: str, names: Sequence[str]) -> None:
    """A :class:`UserError` unless ``--controller`` (whose cheapest size a target asks
    for) is one of the study's ``--controllers``."""
    if controller not in names:
        raise UserError(f"--controller {controller!r} is not among --controllers "
                        f"({', '.join(names)})")


def note(text: str) -> None:
    """Tell the user what a study did besides computing (reused, recomputed, removed)."""
    err_console.print(f"[bold]note:[/] {text}", highlight=False)


def note_overrides(cfg: ScenarioConfig, kinds: Iterable[str],
                   options: Sequence[tuple[str, Sections]] = ()) -> None:
    """A note for each value of the user's configuration that a variant of ``kinds`` or
    ``options`` (the command line's layers) replaces (``studies.scenario.Scenario.
    replaced``, each line once); ``cfg`` as read from its file."""
    from resilient_hems.studies.scenario import resolve_scenario

    lines = (line for kind in kinds
             for line in resolve_scenario(cfg, kind, options=options).replaced())
    for line in dict.fromkeys(lines):
        note(line)


def log_progress(name: str, every_s: float = 30.0) -> Callable[[int, int], None]:
    """Progress as plain lines, for a log rather than a terminal (where rich draws no bar):
    "name: done/total (pct %), elapsed, time left" at most every ``every_s`` and at the end."""
    t0 = time.monotonic()
    state = {"last": -math.inf, "first_done": None}

    def report(done: int, total: int) -> None:
        now = time.monotonic()
        if state["first_done"] is None:
            state["first_done"] = done  # work found done is no speed
        if done < total and now - state["last"] < every_s:
            return
        state["last"] = now
        elapsed = now - t0
        line = f"{name}: {done}/{total} ({100.0 * done / max(total, 1):.0f} %), {elapsed:.0f} s"
        ran = done - state["first_done"]
        if ran > 0 and done < total:
            line += f", about {elapsed / ran * (total - done):.0f} s left"
        err_console.print(line, highlight=False)

    return report


@contextmanager
def progress_bars() -> Iterator[Callable[[str, int], Callable[[int, int], None]]]:
    if not err_console.is_terminal:
        yield log_progress
        return
    with Progress(
        TextColumn("{task.description:>16}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err_console,
        transient=False,
    ) as bars:

        def factory(name: str, total: int) -> Callable[[int, int], None]:
            task = bars.add_task(name, total=total)
            return lambda k, n: bars.update(task, completed=k)

        yield factory


ConfigOpt = Annotated[
    Path | None, typer.Option("--config", "-c", help="scenario TOML (default: the paper's)")
]
