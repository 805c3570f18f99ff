"""SIGINT and SIGTERM as one KeyboardInterrupt in the main thread, never lost.

A signal handler's exception is raised wherever the main thread happens to be; when that is
a finaliser (``__del__``, a weakref callback: dask's futures have them), Python prints
"Exception ignored in ..." with a traceback and the interrupt is gone. So the handler also
leaves the interrupt pending: a loop that waits (a study waiting for its tasks) calls
:func:`raise_if_pending` and ends as if the handler's exception had reached it, and the
swallowed one is not printed; one swallowed after the last such loop is still seen when the
work ends (:func:`interrupt_pending`), so it is never lost."""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

_pending: list[int] = []
"""The signal that came inside :func:`interrupts` (at most one), until it ends."""


def interrupt_pending() -> bool:
    """Whether a signal came inside :func:`interrupts` (and was not seen to end the work:
    one a finaliser swallowed)."""
    return bool(_pending)


def raise_if_pending() -> None:
    """Raise KeyboardInterrupt if a signal came inside :func:`interrupts`."""
    if _pending:
        raise KeyboardInterrupt


@contextmanager
def interrupts() -> Iterator[Callable[[], int]]:
    """SIGINT and SIGTERM as a KeyboardInterrupt in the main thread (the first one; those
    after it are ignored, so that closing is not cut short); yields a function giving the
    signal's number (SIGINT if none was seen). The handlers before are restored after."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: signal.SIGINT.value
        return

    def handle(signum: int, _frame: object) -> None:
        _pending.append(signum)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        raise KeyboardInterrupt

    def unraisable(report: Any) -> None:
        if not (_pending and isinstance(report.exc_value, KeyboardInterrupt)):
            hook_before(report)

    hook_before = sys.unraisablehook
    before = {s: signal.signal(s, handle) for s in (signal.SIGINT, signal.SIGTERM)}
    sys.unraisablehook = unraisable
    try:
        yield lambda: _pending[0] if _pending else signal.SIGINT.value
    finally:
        for s, h in before.items():
            signal.signal(s, h)
        sys.unraisablehook = hook_before
        _pending.clear()
