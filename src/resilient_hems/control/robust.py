"""The MPC's robust option: plan on a PV forecast lowered by the forecaster's own recent
errors, lead by lead (``[controller] robust = "pv_quantile"``).

The supervisor keeps every PV forecast of the last horizon as the forecaster gave it (holes
filled, before the guard's own corrections from the measured PV and its clear-sky cut: the
forecaster's errors, not the guard's); when a step's PV has been measured
(``Observation.pv_last_wh``) it scores each of those forecasts at the lead it was made
with. Per lead index j it keeps exponentially forgotten sums of the squared error and
the squared truth (time constant ``robust_memory_days``), so its relative RMSE is
``r_j = sqrt(sum e^2 / sum truth^2)``, the same measure as ``[forecast] pv_error_pct``. The
plan's PV at lead j is the forecast times ``max(0, 1 - robust_z * r_j)``: a one-sided
margin of ``robust_z`` standard errors, so the plan keeps more in the battery exactly as
far ahead as the forecast has been wrong. A forecaster that has made no error (the perfect
one) is left as it is, bit for bit; until a lead has been scored (the first day) it is left
as it is too, which is the forecast's own claim.

Why PV only: the house temperature and the secondary demand come from the house's own
models and schedule; PV is what the weather decides. Why a derating rather than a reserve
in the battery or a margin in the fridge's band: it needs no change to the solver (its
grid, its warm start) and it acts where the error is.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np


@dataclass
class PVErrorDerating:
    """Scores the PV forecasts against the measured PV and lowers new ones (module
    docstring). ``horizon``: forecast length [steps]; ``memory_steps``: the forgetting's
    time constant [steps]; ``z``: standard errors of margin."""

    horizon: int
    memory_steps: float
    z: float
    _past: deque[np.ndarray] = field(init=False)  # newest first: the forecast of k-1, k-2...
    _sq_error: np.ndarray = field(init=False)
    _sq_truth: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self._past = deque(maxlen=self.horizon)
        self._sq_error = np.zeros(self.horizon)
        self._sq_truth = np.zeros(self.horizon)

    def relative_rmse(self) -> np.ndarray:
        """Each lead's relative RMSE so far (0 where nothing has been scored)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            r = np.sqrt(self._sq_error / self._sq_truth)
        return np.where(self._sq_truth > 0, r, 0.0)

    def score(self, measured_pv_wh: float) -> None:
        """Score the forecasts made before the step just measured: the one made a step ago
        at lead 0, the one before it at lead 1, ..."""
        if not math.isfinite(measured_pv_wh):
            return
        keep = math.exp(-1.0 / self.memory_steps)
        self._sq_error *= keep
        self._sq_truth *= keep
        for lead, pv in enumerate(self._past):
            if lead < len(pv) and math.isfinite(pv[lead]):
                self._sq_error[lead] += (pv[lead] - measured_pv_wh) ** 2
                self._sq_truth[lead] += measured_pv_wh ** 2

    def record(self, pv_wh: np.ndarray) -> None:
        """Keep this step's forecast (as the forecaster gave it, holes filled) for scoring."""
        self._past.appendleft(np.asarray(pv_wh, dtype=float).copy())

    def lower(self, pv_wh: np.ndarray) -> np.ndarray:
        """``pv_wh`` (the forecast the plan uses) lowered lead by lead."""
        r = self.relative_rmse()[: len(pv_wh)]
        if not r.any():
            return pv_wh
        return pv_wh * np.maximum(0.0, 1.0 - self.z * r)
