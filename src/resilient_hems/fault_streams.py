"""The random streams of injected faults: one per fault family, spawned from
``faults.seed``, so a run is reproducible and switching one fault on does not change when
another one strikes. The faults themselves wrap the part they corrupt: sensors in
``sim.faults``, forecasts in ``forecast.faulty``, solves in ``control.mpc.faulty``."""

from __future__ import annotations

import numpy as np

from resilient_hems.config import FaultConfig

SENSOR_NOISE, SENSOR_STALE, FORECAST, SOLVER, DOOR = range(5)
"""The families. A new one goes at the end: ``SeedSequence.spawn``'s i-th child does not
depend on how many are spawned, so the streams before it stay as they were."""


def fault_stream(cfg: FaultConfig, which: int) -> np.random.Generator:
    """The random stream of one fault family (one of the constants above)."""
    return np.random.default_rng(np.random.SeedSequence(cfg.seed).spawn(DOOR + 1)[which])
