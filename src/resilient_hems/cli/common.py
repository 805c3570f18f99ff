"""What every ``hems`` command shares: one-line user errors (exit code 2, never a
traceback), warnings shown as one line, progress bars, the consoles and the --config
option."""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from resilient_hems.config import ConfigError

# a pipe or CI log gets 80 columns by default, too narrow for the results table
out_console = Console(width=max(Console().width, 120))
err_console = Console(stderr=True)


class UserError(Exception):
    """A mistake in the user's input: reported in one line, exit code 2."""


@contextmanager
def user_errors() -> Iterator[None]:
    from resilient_hems.control.mpc.dpaot import KernelBuildError
    from resilient_hems.results import OutputError
    from resilient_hems.weather import WeatherError

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        err_console.print(f"[bold yellow]warning:[/] {message}", highlight=False)

    shown, warnings.showwarning = warnings.showwarning, show
    try:
        yield
    except (ConfigError, WeatherError, OutputError, UserError, KernelBuildError) as err:
        err_console.print(f"[bold red]error:[/] {err}", highlight=False)
        raise typer.Exit(2) from None
    finally:
        warnings.showwarning = shown


def note(text: str) -> None:
    """Tell the user what a study did besides computing (reused, recomputed, removed)."""
    err_console.print(f"[bold]note:[/] {text}", highlight=False)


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
