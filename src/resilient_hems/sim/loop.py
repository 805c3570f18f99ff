"""The closed loop: observe -> forecast -> decide -> apply, one step at a time.

:func:`run_loop` is the whole loop, for any plant (simulated or real), forecaster,
controller, clock and sink; faults wrap the parts they corrupt, never the loop.
:func:`run_closed_loop` runs a scenario's simulated house with the perfect forecast (and
the scenario's sensor and forecast faults) and returns its time series.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass

import pandas as pd

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.base import Controller
from resilient_hems.exogenous import Exogenous
from resilient_hems.forecast.base import Forecaster
from resilient_hems.forecast.faulty import FaultyForecaster
from resilient_hems.forecast.perfect import PerfectForecaster
from resilient_hems.sim.faults import FaultySensors
from resilient_hems.sim.plant import Plant, SimulatedPlant
from resilient_hems.sim.record import FrameSink, Sink, step_record

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class SimClock:
    """The steps of a simulation: their start times, as fast as the loop runs. A wall
    clock for a real house is another iterable of times that waits for each one."""

    times: Sequence[pd.Timestamp]

    def __iter__(self) -> Iterator[pd.Timestamp]:
        return iter(self.times)

    def __len__(self) -> int:
        return len(self.times)


def run_loop(plant: Plant, forecaster: Forecaster, controller: Controller,
             clock: Iterable[pd.Timestamp], sink: Sink, progress: Progress | None = None
             ) -> None:
    """Run the house for every step of ``clock``; each step's record goes to ``sink``,
    ``progress(k, n)`` is called after each step (n: the clock's length, if it has one)."""
    n = len(clock) if hasattr(clock, "__len__") else 0
    for k, now in enumerate(clock, start=1):
        obs = plant.observe(now)
        decision = controller.decide(obs, forecaster.forecast(now, obs))
        sink.append(now, step_record(obs, decision, plant.apply(decision.command, now)))
        if progress is not None:
            progress(k, n)
    sink.close()


def run_closed_loop(
    cfg: ScenarioConfig,
    controller: Controller,
    exo: Exogenous,
    progress: Progress | None = None,
    sink: FrameSink | None = None,
) -> pd.DataFrame:
    """Simulate ``exo.n_steps`` steps of the scenario; the run's time series (its schema is
    checked where it is consumed, :func:`resilient_hems.metrics.run_metrics`, once a run)."""
    plant: Plant = SimulatedPlant.of(cfg, exo)
    forecaster: Forecaster = PerfectForecaster(exo, cfg.controller.horizon_steps)
    if cfg.faults.active:
        plant = FaultySensors(plant, cfg.faults, cfg.simulation.step_s)
        forecaster = FaultyForecaster(forecaster, cfg.faults)
    sink = FrameSink() if sink is None else sink
    run_loop(plant, forecaster, controller, SimClock(exo.times[:exo.n_steps]), sink, progress)
    return sink.frame()
