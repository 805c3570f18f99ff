"""The live service's clock: the step start times ``sim.loop.run_loop`` runs, each yielded
when its time has come by a time source (the simulated house's clock, or the wall clock).

The rules (SERVICE.md, "The service's clock and log"):

* The steps are ``start + i * step_s``, ``i = 0, 1, ...``; a service resumed after a
  logged step goes on at the step after it.
* A step is yielded once ``now() >= t``; until then the clock sleeps, in slices of at most
  ``slice_s`` wall seconds, so that a time source that jumps (a house restarted, a clock
  message) is noticed within a slice, not after a whole computed wait.
* A step that starts late (``now()`` in ``[t, t + step_s)``) is yielded at once: it still
  has time to run.
* A step whose whole length has passed (``now() >= t + step_s``: the service was down, or
  the step before took longer than a step) is missed: reported through ``on_missed``,
  with the others missed with it, before the next step is yielded, and never yielded.
  Running it late would command the house for a time that is over.

So every step up to the last one reached is either yielded or reported missed, once, in
time order; a time source that goes back only makes the clock wait.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import pandas as pd

log = logging.getLogger(__name__)

TimeSource = Callable[[], pd.Timestamp]
"""The time now (tz-aware)."""


@dataclass
class WallTime:
    """A demo time source: ``start`` when made, running ``speed`` simulated seconds per
    wall second (by the monotonic clock, so a change of the system clock does not move
    it). ``wall_s``: the wall clock [s], injectable for tests."""

    start: pd.Timestamp
    speed: float = 1.0
    wall_s: Callable[[], float] = time.monotonic
    _t0_s: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.speed > 0:
            raise ValueError(f"speed must be > 0, not {self.speed}")
        self._t0_s = self.wall_s()

    def now(self) -> pd.Timestamp:
        return self.start + pd.Timedelta(seconds=(self.wall_s() - self._t0_s) * self.speed)


@dataclass
class LiveClock:
    """The steps from ``start``, every ``step_s`` seconds, as their time comes by ``now``
    (a ``sim.loop.Clock``; module docstring).

    ``sleep``: waits so many wall seconds (``time.sleep``; injectable for tests);
    ``speed``: simulated seconds per wall second of ``now`` (a wait of ``x`` simulated
    seconds is a sleep of ``x / speed``); ``stop_after``: the number of steps of the run
    counted from ``start`` (ran or missed), or a time: the steps that start before it
    (None: no end); ``resume_after``: the last step already run or logged (the first step
    yielded is the one after it); ``on_missed``: given the start times of the steps missed
    together, in order; ``slice_s``: the longest single sleep [wall s].

    The clock keeps its place: iterating it again goes on after the last step yielded or
    missed, never back."""

    start: pd.Timestamp
    step_s: int
    now: TimeSource
    sleep: Callable[[float], None] = time.sleep
    stop_after: int | pd.Timestamp | None = None
    resume_after: pd.Timestamp | None = None
    speed: float = 1.0
    on_missed: Callable[[list[pd.Timestamp]], None] | None = None
    slice_s: float = 0.25
    _step: pd.Timedelta = field(init=False, repr=False)
    _next: int = field(init=False, repr=False)  # the index of the next step to yield or miss
    _end: int | None = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.start.tzinfo is None:
            raise ValueError(f"start {self.start} has no UTC offset")
        if self.step_s <= 0:
            raise ValueError(f"step_s must be > 0, not {self.step_s}")
        if not self.speed > 0:
            raise ValueError(f"speed must be > 0, not {self.speed}")
        if not self.slice_s > 0:
            raise ValueError(f"slice_s must be > 0, not {self.slice_s}")
        if isinstance(self.stop_after, int) and self.stop_after < 0:
            raise ValueError(f"stop_after must be >= 0 steps, not {self.stop_after}")
        self._step = pd.Timedelta(seconds=self.step_s)
        self._next = 0 if self.resume_after is None else max(
            0, (self.resume_after - self.start) // self._step + 1)
        stop = self.stop_after
        # the index of the first step not in the run (None: no end): a time's is the first
        # step starting at or after it
        self._end = stop if stop is None or isinstance(stop, int) else max(
            0, -((self.start - stop) // self._step))

    def time_of(self, i: int) -> pd.Timestamp:
        """The start of step ``i``."""
        return self.start + i * self._step

    def _missed(self, upto: int) -> None:
        """Steps from the next one to before ``upto`` passed unrun: report them."""
        times = [self.time_of(i) for i in range(self._next, upto)]
        log.warning("%d step(s) missed, %s to %s", len(times), times[0], times[-1])
        if self.on_missed is not None:
            self.on_missed(times)
        # only once reported: a callback that raised has them again on the next iteration
        self._next = upto

    def __iter__(self) -> Iterator[pd.Timestamp]:
        while self._end is None or self._next < self._end:
            t = self.time_of(self._next)
            now = self.now()
            if now >= t + self._step:
                # the step holding now (the first not over), or the run's end if sooner
                upto = (now - self.start) // self._step
                self._missed(upto if self._end is None else min(upto, self._end))
            elif now >= t:
                self._next += 1
                yield t
            else:
                self.sleep(min((t - now).total_seconds() / self.speed, self.slice_s))
