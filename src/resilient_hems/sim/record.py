"""The step record: one row per simulated step, the schema every run is written in and every
metric is computed from, and the sinks that keep the rows (an in-memory frame, a Parquet
dataset that grows as the run goes, in bounded memory).

The schema is :class:`Col`: a column's name carries its unit (``_c``, ``_wh``, ``_s``; no
suffix: a 0/1 flag, a count or a label), and :data:`DTYPES` its type. ``t_fr_c`` and
``e_bat_wh`` are the true state at the step's start, ``measured_*`` what the controller was
given, ``cmd_*`` what it commanded, ``plant_*`` what the plant did, ``*_next_*`` the state
at the step's end, ``est_*`` the estimator's state (mean and standard deviation) the
controller planned from, ``forecast_pv_*h_wh`` the forecaster's PV, as it said it before
any repair, for the step ending 1, 6 and 24 h after the step's start (NaN where the
forecast did not reach or had a hole), ``step_error`` what made the step take the
safe default when its forecast, estimate or decision raised or passed its deadline, and
``grid_import_wh`` and ``always_on_served_wh`` the energy drawn from the grid and served to
the always-on load (columns added after the others, so the older ones keep their places).

The columns of :data:`SIM_ONLY` are the simulator's truth (``sim.plant.PlantStep``, which
the simulated house's receipt carries for this record alone): no house knows them at the
step (a real one reports what it served a step later, in ``Observation.served``), and a
plant without a simulator records them as NaN (flags: -1, unknown). Nothing on the
controller side reads them.
"""

from __future__ import annotations

import os
import re
from enum import StrEnum
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd

from resilient_hems.messages import Command, Decision, Forecast, Observation, StateEstimate
from resilient_hems.sim.plant import PlantStep, StepResult


class Col(StrEnum):
    """The columns of a step record, in their order on disk."""

    T_FR_C = "t_fr_c"  # true fridge temperature at the step's start [degC]
    E_BAT_WH = "e_bat_wh"  # true battery energy at the step's start [Wh]
    T_HOUSE_C = "t_house_c"  # indoor temperature during the step [degC]
    MEASURED_T_FR_C = "measured_t_fr_c"  # the reading the controller got (NaN: none)
    MEASURED_E_BAT_WH = "measured_e_bat_wh"
    ESTIMATED_STATE = "estimated_state"  # 1: the supervisor replaced a reading
    FORECAST_REPAIRED = "forecast_repaired"  # forecast values the supervisor repaired
    PV_POTENTIAL_WH = "pv_potential_wh"  # what PV could deliver in the step [Wh]
    SECONDARY_DEMAND_WH = "secondary_demand_wh"  # what the lights and fans want [Wh]
    CMD_U_FR = "cmd_u_fr"
    CMD_U_S = "cmd_u_s"
    CMD_CHARGE = "cmd_charge"
    CMD_DISCHARGE = "cmd_discharge"
    CMD_RATE = "cmd_rate"  # x_bat: multiple of the normal charge limit
    SOURCE = "source"  # messages.DecisionSource
    SOLVE_STATUS = "solve_status"  # messages.status_text
    SOLVE_TIME_S = "solve_time_s"
    SOLVE_GAP = "solve_gap"
    OBJECTIVE = "objective"
    PLANT_FRIDGE_ON = "plant_fridge_on"  # compressor actually powered
    PLANT_SECONDARY_ON = "plant_secondary_on"
    PLANT_SHORTFALL = "plant_shortfall"  # the commanded loads could not all be supplied
    # 1: the fridge could have had power (AC bus up, energy for it alone; sim/plant.py)
    PLANT_FRIDGE_POWER_AVAILABLE = "plant_fridge_power_available"
    PLANT_HOUSE_LOAD_WH = "plant_house_load_wh"  # DC energy drawn by the inverter [Wh]
    PLANT_PV_USED_WH = "plant_pv_used_wh"
    PLANT_PV_SPILLED_WH = "plant_pv_spilled_wh"
    PLANT_CHARGE_WH = "plant_charge_wh"
    PLANT_DISCHARGE_WH = "plant_discharge_wh"
    T_FR_NEXT_C = "t_fr_next_c"  # fridge temperature at the step's end [degC]
    E_BAT_NEXT_WH = "e_bat_next_wh"
    SECONDARY_SERVED_WH = "secondary_served_wh"
    FRIDGE_ENERGY_WH = "fridge_energy_wh"  # energy the compressor drew [Wh]
    EST_T_FR_C = "est_t_fr_c"  # the estimate the controller planned from [degC]
    EST_T_FR_SD_C = "est_t_fr_sd_c"  # its standard deviation [degC]
    EST_E_BAT_WH = "est_e_bat_wh"  # NaN: the battery not seen [Wh]
    EST_E_BAT_SD_WH = "est_e_bat_sd_wh"
    FORECAST_PV_1H_WH = "forecast_pv_1h_wh"  # PV forecast for the step ending 1 h on [Wh]
    FORECAST_PV_6H_WH = "forecast_pv_6h_wh"
    FORECAST_PV_24H_WH = "forecast_pv_24h_wh"
    # 1: the house followed its own rule, the command it held having expired (sim/plant.py)
    PLANT_OWN_RULE = "plant_own_rule"
    # "": the step's forecast, estimate and decision ran in time; else the part that failed
    # and why ("forecast: ValueError: ...", "deadline: ..."), and the step took the safe default
    STEP_ERROR = "step_error"
    # energy drawn from the grid in the step (0 while it is down; sim/plant.py) [Wh]
    GRID_IMPORT_WH = "grid_import_wh"
    # AC energy served to the always-on load ([loads] always_on_w) [Wh]
    ALWAYS_ON_SERVED_WH = "always_on_served_wh"


_INT = {Col.CMD_U_FR, Col.CMD_U_S, Col.CMD_CHARGE, Col.CMD_DISCHARGE, Col.PLANT_FRIDGE_ON,
        Col.PLANT_SECONDARY_ON, Col.PLANT_SHORTFALL, Col.PLANT_FRIDGE_POWER_AVAILABLE,
        Col.PLANT_OWN_RULE}
_TEXT = {Col.SOURCE, Col.SOLVE_STATUS, Col.STEP_ERROR}
DTYPES: dict[Col, str] = {
    c: "string" if c in _TEXT else "int64" if c in _INT else "float64" for c in Col
}
"""The type of every column."""

FORECAST_LEADS_H = (1, 6, 24)
"""Leads of the recorded PV forecasts [h]: ``Col.FORECAST_PV_*H_WH``, in this order."""

MAY_BE_NAN = (Col.OBJECTIVE, Col.SOLVE_GAP, Col.MEASURED_T_FR_C, Col.MEASURED_E_BAT_WH,
              Col.EST_E_BAT_WH, Col.EST_E_BAT_SD_WH, Col.FORECAST_PV_1H_WH,
              Col.FORECAST_PV_6H_WH, Col.FORECAST_PV_24H_WH)
"""Columns in which NaN (or inf) is a value (no plan, no reading, no estimate of a battery
never seen, a forecast that did not reach), not a defect."""

SIM_ONLY = (Col.T_FR_C, Col.E_BAT_WH, Col.T_HOUSE_C, Col.PV_POTENTIAL_WH,
            Col.SECONDARY_DEMAND_WH, Col.PLANT_FRIDGE_ON, Col.PLANT_SECONDARY_ON,
            Col.PLANT_SHORTFALL, Col.PLANT_FRIDGE_POWER_AVAILABLE, Col.PLANT_HOUSE_LOAD_WH,
            Col.PLANT_PV_USED_WH, Col.PLANT_PV_SPILLED_WH, Col.PLANT_CHARGE_WH,
            Col.PLANT_DISCHARGE_WH, Col.T_FR_NEXT_C, Col.E_BAT_NEXT_WH, Col.SECONDARY_SERVED_WH,
            Col.FRIDGE_ENERGY_WH, Col.PLANT_OWN_RULE, Col.GRID_IMPORT_WH,
            Col.ALWAYS_ON_SERVED_WH)
"""The simulation-only columns: the simulator's truth of the step (module docstring)."""

UNKNOWN_FLAG = -1
"""A simulation-only flag of a plant without a simulator: not known."""

_NAN = float("nan")
NO_TRUTH = PlantStep(
    t_fr_c=_NAN, e_bat_wh=_NAN, t_house_c=_NAN, pv_potential_wh=_NAN,
    secondary_demand_wh=_NAN, fridge_energy_wh=_NAN,
    result=StepResult(t_fr_c=_NAN, e_bat_wh=_NAN, fridge_on=UNKNOWN_FLAG,
                      secondary_on=UNKNOWN_FLAG, shortfall=UNKNOWN_FLAG,
                      fridge_power_available=UNKNOWN_FLAG, house_load_wh=_NAN,
                      pv_used_wh=_NAN, pv_spilled_wh=_NAN, charge_wh=_NAN, discharge_wh=_NAN,
                      grid_import_wh=_NAN, always_on_wh=_NAN),
    command=Command(u_fr=UNKNOWN_FLAG, u_s=UNKNOWN_FLAG), own_rule=UNKNOWN_FLAG)
"""The simulation-only values of a step whose plant has no simulator's truth."""

NO_PV_FORECAST = (_NAN,) * len(FORECAST_LEADS_H)
"""The recorded PV forecast of a step without a forecast (its forecaster raised)."""

StepRecord = tuple[Any, ...]
"""One row: the values of :class:`Col`'s columns, in order."""


def pv_at_leads(forecast: Forecast, step_s: int) -> tuple[float, ...]:
    """The forecast's PV for the steps ending ``FORECAST_LEADS_H`` after its first step's
    start (index lead / step - 1; NaN beyond its end) [Wh]."""
    n = len(forecast.pv_wh)
    return tuple(float(forecast.pv_wh[i]) if (i := h * 3600 // step_s - 1) < n else float("nan")
                 for h in FORECAST_LEADS_H)


def step_record(obs: Observation | None, estimate: StateEstimate,
                pv_forecast: tuple[float, ...], decision: Decision, step: PlantStep | None,
                error: str = "") -> StepRecord:
    """The row of one step; ``obs``: None when the plant's observe raised (no reading);
    ``pv_forecast``: the forecast's PV at the recorded leads (:func:`pv_at_leads`,
    :data:`NO_PV_FORECAST`); ``step``: the simulator's truth (None: a plant without one,
    :data:`NO_TRUTH`); ``error``: what made the step fail (``Col.STEP_ERROR``)."""
    cmd = decision.command
    step = NO_TRUTH if step is None else step
    res = step.result
    t_read, e_read = (_NAN, _NAN) if obs is None else (obs.t_fr_c, obs.e_bat_wh)
    return (
        step.t_fr_c, step.e_bat_wh, step.t_house_c, t_read, e_read,
        float(decision.estimated_state), float(decision.forecast_repaired),
        step.pv_potential_wh, step.secondary_demand_wh,
        cmd.u_fr, cmd.u_s, cmd.charge, cmd.discharge, cmd.rate,
        decision.source.value, decision.status_text, decision.solve_time_s, decision.gap,
        decision.objective,
        res.fridge_on, res.secondary_on, res.shortfall, res.fridge_power_available,
        res.house_load_wh, res.pv_used_wh,
        res.pv_spilled_wh, res.charge_wh, res.discharge_wh, res.t_fr_c, res.e_bat_wh,
        res.secondary_on * step.secondary_demand_wh, step.fridge_energy_wh,
        estimate.t_fr_c, estimate.t_fr_sd_c, estimate.e_bat_wh, estimate.e_bat_sd_wh,
        *pv_forecast, step.own_rule, error, res.grid_import_wh, res.always_on_wh,
    )


def records_frame(times: list[pd.Timestamp], rows: list[StepRecord]) -> pd.DataFrame:
    """Rows as a typed frame indexed by the steps' start times."""
    index = pd.DatetimeIndex(times, name="time")
    frame = pd.DataFrame.from_records(rows, columns=[c.value for c in Col], index=index,
                                      nrows=len(rows))
    return frame.astype({c.value: t for c, t in DTYPES.items()})


def check_schema(frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` if it has every column of the schema with finite values where NaN is not a
    value; a ValueError naming the first defect otherwise."""
    missing = [c.value for c in Col if c.value not in frame.columns]
    if missing:
        raise ValueError(f"step records lack the column(s) {', '.join(missing)}")
    numeric = [c.value for c in Col if c not in _TEXT and c not in MAY_BE_NAN]
    values = frame[numeric].to_numpy(dtype=float)
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ValueError(f"step records hold a non-finite value in column {numeric[col]} "
                         f"at {frame.index[row]}")
    return frame


class Sink(Protocol):
    """Where the loop puts each step's record."""

    def append(self, time: pd.Timestamp, record: StepRecord) -> None: ...

    def close(self) -> None: ...


class RunSink(Sink, Protocol):
    """A sink that gives the run's time series back (:meth:`frame`)."""

    def frame(self) -> pd.DataFrame: ...


class FrameSink:
    """Keeps the rows in memory; :meth:`frame` is the run's time series."""

    def __init__(self) -> None:
        self.times: list[pd.Timestamp] = []
        self.rows: list[StepRecord] = []

    def append(self, time: pd.Timestamp, record: StepRecord) -> None:
        self.times.append(time)
        self.rows.append(record)

    def close(self) -> None:
        pass

    def frame(self) -> pd.DataFrame:
        return records_frame(self.times, self.rows)


_PART = re.compile(r"part-(\d+)\.parquet")


def next_part_number(folder: Path) -> int:
    """One more than the highest ``part-NNNNN.parquet`` in ``folder`` (0: none)."""
    if not folder.is_dir():
        return 0
    numbers = [int(m.group(1)) for p in folder.iterdir() if (m := _PART.fullmatch(p.name))]
    return max(numbers, default=-1) + 1


class ParquetSink:
    """Writes the rows as a Parquet dataset (a folder of part files of ``every`` steps each,
    ``part-00000.parquet``, ...) as the run goes: each part is complete on disk (written
    under a temporary name, then renamed), so a run that dies keeps every finished part and
    ``pandas.read_parquet(folder)`` reads them back in order. ``close`` writes the last,
    shorter part.

    Memory is bounded: it holds only the rows of the part being filled (:attr:`held`, at
    most ``every``); :meth:`frame` reads its own parts back. A sink on a folder that holds
    parts already (a run restarted into it) numbers its parts after the highest there, so
    it never overwrites one and the folder reads back in the order the rows came."""

    def __init__(self, folder: Path, every: int = 144):
        if every < 1:
            raise ValueError(f"a part holds at least one row, not every={every}")
        self.folder, self.every = Path(folder), every
        self._times: list[pd.Timestamp] = []
        self._rows: list[StepRecord] = []
        self._next = next_part_number(self.folder)
        self.parts: list[Path] = []  # the parts this sink wrote, in order

    @property
    def held(self) -> int:
        """Rows held in memory, not yet in a part."""
        return len(self._rows)

    def append(self, time: pd.Timestamp, record: StepRecord) -> None:
        self._times.append(time)
        self._rows.append(record)
        if len(self._rows) >= self.every:
            self._flush()

    def _flush(self) -> None:
        part = records_frame(self._times, self._rows)
        self.folder.mkdir(parents=True, exist_ok=True)
        final = self.folder / f"part-{self._next:05d}.parquet"
        tmp = final.with_name(f".{final.name}.tmp")
        part.to_parquet(tmp, engine="pyarrow")
        os.replace(tmp, final)
        self.parts.append(final)
        self._next += 1
        self._times, self._rows = [], []

    def close(self) -> None:
        if self._rows:
            self._flush()

    def frame(self) -> pd.DataFrame:
        """The rows this sink was given, in order: its parts read back, then any rows not
        yet written."""
        frames = [pd.read_parquet(p, engine="pyarrow") for p in self.parts]
        if self._rows or not frames:
            frames.append(records_frame(self._times, self._rows))
        return frames[0] if len(frames) == 1 else pd.concat(frames)
