"""The loop's vocabulary: what a plant reports (an observation keyed by time) and
acknowledges (a command received), what a forecaster predicts, what a controller commands
(with a lease) and why. Every layer that takes part in a closed loop (control, sim, and
later the live service) speaks in these types, so this module imports nothing from the
package.

Statuses and sources are ``StrEnum``s whose values are the strings written to a run's time
series (``solve_status``, ``source``), so records on disk read as before.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import pandas as pd


class SolveStatus(StrEnum):
    """How a controller's solve ended (``NONE``: the controller does not solve)."""

    OPTIMAL = "optimal"
    TIME_LIMIT = "time_limit"  # stopped by the time limit; a plan only if an incumbent exists
    INFEASIBLE = "infeasible"
    NO_SOLUTION = "no_solution"  # the solver ended without any plan
    INJECTED_FAILURE = "injected_failure"  # fault injection: the solve was made to fail
    ERROR = "error"  # the solver raised; the exception is in the detail
    OTHER = "other"  # any other solver outcome; the solver's own text is the detail
    NO_MEASUREMENT = "no valid measurement"  # the supervisor held the safe default
    # the step's forecast, estimate or decision raised or passed its deadline: the
    # supervisor's safe default (the record's step_error says what happened)
    STEP_FAILED = "step failed"
    NONE = ""

    @property
    def has_plan(self) -> bool:
        """Whether a solve that ended so may carry a plan worth checking."""
        return self in (SolveStatus.OPTIMAL, SolveStatus.TIME_LIMIT)


def status_text(status: SolveStatus, detail: str = "") -> str:
    """The status as written to a record: errors keep their exception ("error: ValueError:
    ..."), other solver outcomes the solver's own words."""
    if status is SolveStatus.ERROR:
        return f"error: {detail}" if detail else status.value
    if status is SolveStatus.OTHER and detail:
        return detail
    return status.value


class DecisionSource(StrEnum):
    """Which link of the fallback chain produced a command."""

    MPC = "mpc"  # a fresh plan
    PREVIOUS_PLAN = "previous_plan"  # the last usable plan, shifted by the steps since
    FALLBACK = "fallback"  # the baseline rule inside the MPC, after the plans failed
    BASELINE = "baseline"  # the baseline controller itself
    SAFE_DEFAULT = "safe_default"  # the supervisor's hardware-safe default
    # the grid up and no outage expected within the horizon: the supervisor's normal mode
    # (the loads passed through, the battery kept full), no controller asked
    NORMAL = "normal"


DEGRADED_SOURCES = (DecisionSource.PREVIOUS_PLAN, DecisionSource.FALLBACK,
                    DecisionSource.SAFE_DEFAULT)
"""Sources of a step the MPC's fresh plan did not command (for the MPC's runs): the results
table's "degraded steps", in this order (``report.tables``)."""


@dataclass(frozen=True)
class Served:
    """What the plant did over a step, as the house's meters report it: whether the
    compressor and the secondary circuit were powered, the battery's charge and discharge
    energy (at its terminals, before its losses) [Wh], and whether the charge controller
    ended the step with the battery full (what it shows as "float")."""

    fridge_on: int
    secondary_on: int
    charge_wh: float
    discharge_wh: float
    battery_full: bool = False


class GridStatus(StrEnum):
    """Whether the utility grid feeds the house."""

    UP = "up"
    DOWN = "down"  # an outage: the house runs on its PV and battery alone


@dataclass(frozen=True)
class Observation:
    """What the house reports at ``time``, the start of a step: its readings (NaN =
    missing) and their ages [s]; ``served``, what it did over the step before (None: no
    step yet), so the outcome of a command arrives with the next observation; the grid's
    status; and the readings of sensors not every house has (None: no such sensor, NaN: the
    sensor gave nothing).

    Observations are keyed by ``time``, as a real house's readings are: nothing in the
    loop may rely on a simulator's step index.

    The grid defaults to down: this package keeps a house through an outage, and a house
    that does not say is run as if it had none."""

    time: pd.Timestamp
    t_fr_c: float
    e_bat_wh: float
    t_fr_age_s: float = 0.0
    e_bat_age_s: float = 0.0
    pv_last_wh: float = float("nan")  # PV potential measured over the previous step [Wh]
    served: Served | None = None
    grid: GridStatus = GridStatus.DOWN
    t_house_c: float | None = None  # indoor temperature now [degC]; None: no thermometer
    pv_w: float | None = None  # PV power, mean over the previous step [W]; None: no meter


class StateSource(StrEnum):
    """Where an estimated state variable comes from this step."""

    MEASURED = "measured"  # a valid reading was used (as read, or filtered)
    MODEL = "model"  # no valid reading: the last estimate propagated through the model
    PRIOR = "prior"  # no reading yet: the prior (the fridge: its band's middle)
    UNSEEN = "unseen"  # nothing to go on (NaN)
    OPEN_LOOP = "open_loop"  # the house has no such sensor: the model alone, by design


FRESH_SOURCES = (StateSource.MEASURED, StateSource.OPEN_LOOP)
"""Sources a controller may plan from for as long as they last: a reading, or the model of
a variable the house has no sensor for (``[estimator]``'s fridge_sensor, battery_sensor)."""


@dataclass(frozen=True)
class StateEstimate:
    """The state a controller plans from at the start of a step: mean and standard
    deviation of the fridge temperature [degC] and the battery energy [Wh] (NaN: not
    seen); where each came from; and the steps since each had a valid reading."""

    t_fr_c: float
    t_fr_sd_c: float
    e_bat_wh: float
    e_bat_sd_wh: float
    t_fr_source: StateSource
    e_bat_source: StateSource
    t_fr_steps_unread: int = 0
    e_bat_steps_unread: int = 0

    @property
    def measured(self) -> bool:
        """Both variables rest on a valid reading this step."""
        return (self.t_fr_source is StateSource.MEASURED
                and self.e_bat_source is StateSource.MEASURED)


@dataclass(frozen=True)
class Forecast:
    """Exogenous inputs from the current step on (index 0 = the step starting at ``time``);
    per-step energies [Wh], temperatures [degC].

    ``grid_wh``: the energy the house expects the grid can supply in each step [Wh], 0
    where it expects an outage (a storm watch: the outage's steps within the horizon);
    None: no grid expected at all (the grid is down, or nothing is known of it)."""

    pv_wh: np.ndarray
    t_house_c: np.ndarray
    secondary_wh: np.ndarray
    pv_clearsky_wh: np.ndarray | None = None  # physical upper bound of pv_wh, if known
    time: pd.Timestamp | None = None  # when the forecast was made (its first step's start)
    grid_wh: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.pv_wh)


@dataclass(frozen=True)
class Command:
    """What the house is told to do for one step: loads on/off and the charge controller's
    c and x_bat. ``expires_at``: the command's lease; a house still holding it at a step
    that starts at or after that time has heard nothing newer and falls back on its own
    rule (the fridge on its thermostat, the secondary circuit shed, normal charging), so a
    silent controller never leaves a load latched. The loop sets it on every command it
    sends (``[supervisor] command_lease_steps`` ahead); None: a command that never expires
    (one built by hand)."""

    u_fr: int
    u_s: int
    charge: int = 1
    rate: float = 1.0  # x_bat: multiple of the normal charge limit (2 = fast)
    discharge: int = 1
    expires_at: pd.Timestamp | None = None


@dataclass(frozen=True)
class Ack:
    """A plant's receipt of a command: the command it now holds (with its lease) and the
    start of the step it was sent for. It is all a house can say at once: what the command
    did arrives in the next observation (``Observation.served``)."""

    command: Command
    time: pd.Timestamp


@dataclass(frozen=True)
class Decision:
    """A command and its provenance, so every step of a run can be audited."""

    command: Command
    source: DecisionSource
    solve_time_s: float = 0.0
    status: SolveStatus = SolveStatus.NONE
    status_detail: str = ""
    gap: float = 0.0
    objective: float = float("nan")
    estimated_state: bool = False  # a measurement was replaced by the supervisor's estimate
    forecast_repaired: int = 0  # forecast values the supervisor filled, padded or cut

    @property
    def status_text(self) -> str:
        return status_text(self.status, self.status_detail)
