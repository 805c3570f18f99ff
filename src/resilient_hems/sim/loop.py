"""The closed loop: observe -> forecast -> estimate -> decide -> apply, one step at a time.

:func:`run_loop` is the whole loop, for any plant (simulated or real), forecaster,
estimator, supervised controller, clock and sink; faults wrap the parts they corrupt, never
the loop. :func:`run_closed_loop` runs a scenario's simulated house with the scenario's
forecaster and estimator (and its sensor and forecast faults) and returns its time series.

What the loop guarantees each step, whatever its parts do:

* A command goes to the plant, with its lease: ``expires_at`` = the step's start plus
  ``[supervisor] command_lease_steps`` steps (a house that hears nothing newer by then
  follows its own rule, ``sim.plant``).
* An exception from the plant's observe, the forecaster, the estimator or the supervised
  controller, or a decide path (forecast, estimate, decide) that took longer than
  ``[supervisor] step_deadline_s`` by the wall clock, gives the step the supervisor's safe
  default (``Supervisor.fail_safe``, from the parts that did not fail), is recorded in the
  step's ``step_error`` (the part, the exception's type and the first line of its message;
  or the time taken) and logged, and the loop goes on. When the forecaster raises, the
  estimator still runs (on :data:`NO_FORECAST`, so that it keeps counting what was served).
  The deadline is checked after the path returns: in a simulation, time waits for the
  loop; a part that never returns is for the live service's watchdog. (The MPC's own solve
  deadline, ``controller.solve_deadline_s``, abandons a solve in a worker thread; the
  whole path cannot be abandoned so: a forecaster or an estimator left running would
  change its state under the next step.)
* The plant's receipt is all the controller side could get back: what the command did
  arrives in the next observation. The simulator's receipt also carries the step's truth,
  which goes to the record's simulation-only columns (``sim.record.SIM_ONLY``) and nowhere
  else. The plant's apply is not guarded: in a simulation its failure is a bug.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator, Sequence, Sized
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pandas as pd

from resilient_hems.config import ScenarioConfig, SupervisorConfig
from resilient_hems.control.supervisor import Supervisor
from resilient_hems.estimate import Estimator, make_estimator
from resilient_hems.exogenous import Exogenous
from resilient_hems.forecast.base import Forecaster
from resilient_hems.forecast.factory import make_forecaster
from resilient_hems.forecast.faulty import FaultyForecaster
from resilient_hems.forecast.grid import with_grid
from resilient_hems.messages import Command, Decision, Forecast, Observation, StateEstimate
from resilient_hems.sim.faults import FaultySensors, failing_forecaster
from resilient_hems.sim.plant import Plant, SimulatedAck, SimulatedPlant
from resilient_hems.sim.record import (
    NO_PV_FORECAST,
    FrameSink,
    RunSink,
    Sink,
    pv_at_leads,
    step_record,
)

Progress = Callable[[int, int], None]

log = logging.getLogger(__name__)

NO_FORECAST = Forecast(pv_wh=np.full(1, np.nan), t_house_c=np.full(1, np.nan),
                       secondary_wh=np.full(1, np.nan))
"""What the estimator is given in a step whose forecaster raised: one unknown step (an
estimator keeps its last house temperature where the forecast has none)."""

DEFAULT_LIMITS = SupervisorConfig()
"""The step deadline and command lease of a loop run without a configuration."""

MAX_ERROR_CHARS = 200
"""A recorded failure is cut to this length [characters]."""


@dataclass(frozen=True)
class SimClock:
    """The steps of a simulation: their start times, as fast as the loop runs. A wall
    clock for a real house is another iterable of times that waits for each one."""

    times: Sequence[pd.Timestamp]
    step_s: int

    def __iter__(self) -> Iterator[pd.Timestamp]:
        return iter(self.times)

    def __len__(self) -> int:
        return len(self.times)


class Clock(Protocol):
    """The start times of the steps, and their length [s]."""

    step_s: int

    def __iter__(self) -> Iterator[pd.Timestamp]: ...


def failure_text(part: str, exc: BaseException) -> str:
    """How a failed part is recorded: "part: Type: first line of the message", at most
    :data:`MAX_ERROR_CHARS` characters."""
    lines = str(exc).strip().splitlines()
    text = f"{part}: {type(exc).__name__}" + (f": {lines[0]}" if lines else "")
    return text if len(text) <= MAX_ERROR_CHARS else text[:MAX_ERROR_CHARS - 3] + "..."


def leased(command: Command, expires_at: pd.Timestamp) -> Command:
    """``command`` with its lease ending at ``expires_at`` (what ``dataclasses.replace``
    does, in a third of its time)."""
    return Command(command.u_fr, command.u_s, command.charge, command.rate, command.discharge,
                   expires_at)


@dataclass
class _Path:
    """What one step's decide path produced before it ended, and why it failed ("": it
    did not)."""

    obs: Observation | None = None
    forecast: Forecast | None = None
    estimate: StateEstimate | None = None
    decision: Decision | None = None
    error: str = ""


def _decide(plant: Plant, forecaster: Forecaster, estimator: Estimator,
            controller: Supervisor, now: pd.Timestamp) -> _Path:
    """observe -> forecast -> estimate -> decide, each part's exception caught (module
    docstring)."""
    out, part = _Path(), "observe"
    try:
        out.obs = plant.observe(now)
        part = "forecast"
        out.forecast = forecaster.forecast(now, out.obs)
    except Exception as exc:  # any failure of a part is the step's, not the loop's
        out.error = failure_text(part, exc)
    if out.obs is None:
        return out
    try:
        out.estimate = estimator.estimate(
            out.obs, NO_FORECAST if out.forecast is None else out.forecast)
    except Exception as exc:
        out.error = out.error or failure_text("estimate", exc)
    if out.error or out.forecast is None or out.estimate is None:
        return out
    try:
        out.decision = controller.decide(out.obs, out.forecast, out.estimate)
    except Exception as exc:
        out.error = failure_text("decide", exc)
    return out


def run_loop(plant: Plant, forecaster: Forecaster, estimator: Estimator,
             controller: Supervisor, clock: Clock, sink: Sink,
             progress: Progress | None = None, limits: SupervisorConfig = DEFAULT_LIMITS
             ) -> None:
    """Run the house for every step of ``clock``; each step's record goes to ``sink``,
    ``progress(k, n)`` is called after each step (n: the clock's length, if it has one).
    ``limits``: the step deadline and the command lease (``[supervisor]``); a failed step
    gets the supervisor's safe default (module docstring)."""
    n = len(clock) if isinstance(clock, Sized) else 0
    lease = pd.Timedelta(seconds=limits.command_lease_steps * clock.step_s)
    # a simulation's clock knows its times: every lease's end at once (a Timestamp sum a
    # step would cost about 9 us, a fifth of a percent of an MPC step)
    ends = iter(pd.DatetimeIndex(clock.times) + lease) if isinstance(clock, SimClock) else None
    deadline_s = limits.step_deadline_s
    for k, now in enumerate(clock, start=1):
        started = time.perf_counter()
        path = _decide(plant, forecaster, estimator, controller, now)
        took_s = time.perf_counter() - started
        decision, estimate, error = path.decision, path.estimate, path.error
        if not error and took_s > deadline_s:
            error = (f"deadline: forecast, estimate and decision took {took_s:.3f} s, "
                     f"over the step's {deadline_s:g} s")
        if error or decision is None or estimate is None:
            log.warning("step %s: %s; the safe default", now, error)
            decision, estimate = controller.fail_safe(now, path.obs, path.forecast, estimate)
        ack = plant.apply(leased(decision.command, now + lease if ends is None else next(ends)),
                          now)
        truth = ack.truth if isinstance(ack, SimulatedAck) else None
        forecast = path.forecast
        pv = NO_PV_FORECAST if forecast is None else pv_at_leads(forecast, clock.step_s)
        sink.append(now, step_record(path.obs, estimate, pv, decision, truth, error))
        if progress is not None:
            progress(k, n)
    sink.close()


def sensors_of(cfg: ScenarioConfig, plant: Plant) -> Plant:
    """``plant`` as the scenario's controller side reads it: behind its sensor faults
    (``[faults]``) when it has any."""
    return FaultySensors(plant, cfg.faults, cfg.simulation.step_s) if cfg.faults.active else plant


def forecaster_of(cfg: ScenarioConfig, exo: Exogenous) -> Forecaster:
    """The scenario's forecaster (``[forecast]``), behind its forecast faults when it has
    any, and failing at its seeded steps (``[faults] forecaster_failure_rate``)."""
    forecaster: Forecaster = make_forecaster(cfg, exo)
    if cfg.faults.active:
        forecaster = FaultyForecaster(forecaster, cfg.faults)
    return failing_forecaster(forecaster, cfg.faults, exo.times)


def run_closed_loop(
    cfg: ScenarioConfig,
    controller: Supervisor,
    exo: Exogenous,
    progress: Progress | None = None,
    sink: RunSink | None = None,
) -> pd.DataFrame:
    """Simulate ``exo.n_steps`` steps of the scenario with its forecaster (``[forecast]``)
    and estimator (``[estimator]``); the run's time series (its schema is checked where it
    is consumed, :func:`resilient_hems.metrics.run_metrics`, once a run). The grid the house
    expects (``[grid]``, ``forecast.grid``) is added outermost, after any fault."""
    step = cfg.simulation.step_s
    sink = FrameSink() if sink is None else sink
    forecaster = with_grid(forecaster_of(cfg, exo), exo.grid, cfg.controller.horizon_steps,
                           step)
    run_loop(sensors_of(cfg, SimulatedPlant.of(cfg, exo)), forecaster,
             make_estimator(cfg), controller,
             SimClock(exo.times[:exo.n_steps], step), sink, progress, cfg.supervisor)
    return sink.frame()
