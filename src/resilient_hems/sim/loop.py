"""The closed loop: observe -> forecast -> estimate -> decide -> apply, one step at a time.

:func:`run_loop` is the whole loop, for any plant (simulated or real), forecaster,
estimator, supervised controller, clock and sink; faults wrap the parts they corrupt, never
the loop. :func:`run_closed_loop` runs a scenario's simulated house with the scenario's
forecaster and estimator (and its sensor and forecast faults) and returns its time series.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence, Sized
from dataclasses import dataclass
from typing import Protocol

import pandas as pd

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.supervisor import Supervisor
from resilient_hems.estimate import Estimator, make_estimator
from resilient_hems.exogenous import Exogenous
from resilient_hems.forecast.base import Forecaster
from resilient_hems.forecast.factory import make_forecaster
from resilient_hems.forecast.faulty import FaultyForecaster
from resilient_hems.sim.faults import FaultySensors
from resilient_hems.sim.plant import Plant, SimulatedPlant
from resilient_hems.sim.record import FrameSink, Sink, pv_at_leads, step_record

Progress = Callable[[int, int], None]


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


def run_loop(plant: Plant, forecaster: Forecaster, estimator: Estimator,
             controller: Supervisor, clock: Clock, sink: Sink,
             progress: Progress | None = None) -> None:
    """Run the house for every step of ``clock``; each step's record goes to ``sink``,
    ``progress(k, n)`` is called after each step (n: the clock's length, if it has one)."""
    n = len(clock) if isinstance(clock, Sized) else 0
    for k, now in enumerate(clock, start=1):
        obs = plant.observe(now)
        forecast = forecaster.forecast(now, obs)
        estimate = estimator.estimate(obs, forecast)
        decision = controller.decide(obs, forecast, estimate)
        step = plant.apply(decision.command, now)
        sink.append(now, step_record(obs, estimate, pv_at_leads(forecast, clock.step_s),
                                     decision, step))
        if progress is not None:
            progress(k, n)
    sink.close()


def run_closed_loop(
    cfg: ScenarioConfig,
    controller: Supervisor,
    exo: Exogenous,
    progress: Progress | None = None,
    sink: FrameSink | None = None,
) -> pd.DataFrame:
    """Simulate ``exo.n_steps`` steps of the scenario with its forecaster (``[forecast]``)
    and estimator (``[estimator]``); the run's time series (its schema is checked where it
    is consumed, :func:`resilient_hems.metrics.run_metrics`, once a run)."""
    step = cfg.simulation.step_s
    plant: Plant = SimulatedPlant.of(cfg, exo)
    forecaster: Forecaster = make_forecaster(cfg, exo)
    if cfg.faults.active:
        plant = FaultySensors(plant, cfg.faults, step)
        forecaster = FaultyForecaster(forecaster, cfg.faults)
    sink = FrameSink() if sink is None else sink
    run_loop(plant, forecaster, make_estimator(cfg), controller,
             SimClock(exo.times[:exo.n_steps], step), sink, progress)
    return sink.frame()
