"""The one interface every controller implements: ``decide(observation, forecast)``.

A controller sees the measured state and a forecast over its horizon whose first entry is
the current step (``messages``), and returns a :class:`~resilient_hems.messages.Decision`:
the plant command plus where it came from and what the solve cost, so every step of a run
can be audited.
"""

from __future__ import annotations

from typing import Protocol

from resilient_hems.messages import Decision, Forecast, Observation


class Controller(Protocol):
    """Anything that turns an observation and a forecast into a decision."""

    name: str

    def decide(self, obs: Observation, forecast: Forecast) -> Decision: ...
