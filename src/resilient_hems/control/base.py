"""The one interface every controller implements: ``decide(observation, forecast)``.

A controller sees the measured state and a forecast over its horizon whose first entry is
the current step, and returns a :class:`Decision`: the plant command plus where it came
from and what the solve cost, so every step of a run can be audited.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import pandas as pd

from resilient_hems.sim.plant import Command


@dataclass(frozen=True)
class Observation:
    """Measurements at the start of step ``k``; NaN = missing; ages in seconds."""

    k: int
    time: pd.Timestamp
    t_fr_c: float
    e_bat_wh: float
    t_fr_age_s: float = 0.0
    e_bat_age_s: float = 0.0
    pv_last_wh: float = float("nan")  # PV potential measured over the previous step [Wh]


@dataclass(frozen=True)
class Forecast:
    """Exogenous inputs from the current step on (index 0 = now); per-step energies [Wh]."""

    pv_wh: np.ndarray
    t_house_c: np.ndarray
    secondary_wh: np.ndarray
    pv_clearsky_wh: np.ndarray | None = None  # physical upper bound of pv_wh, if known

    def __len__(self) -> int:
        return len(self.pv_wh)


@dataclass(frozen=True)
class Decision:
    """A command and its provenance (``source``: mpc, baseline, fallback)."""

    command: Command
    source: str
    solve_time_s: float = 0.0
    status: str = ""
    gap: float = 0.0
    objective: float = float("nan")
    extra: dict[str, float] = field(default_factory=dict)


class Controller(Protocol):
    """Anything that turns an observation and a forecast into a decision."""

    name: str

    def decide(self, obs: Observation, forecast: Forecast) -> Decision: ...
