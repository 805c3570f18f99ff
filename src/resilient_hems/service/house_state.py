"""The simulated house's state folder (``hems house --state DIR``): ``DIR/house.json``, what
a house killed at any instant (kill -9, a power cut) needs to go on at the step after its
last one, with the state it had (SERVICE.md, "The house's state").

One JSON file, written after each step and replaced atomically (a temporary file in the
same folder, synced, renamed over the old one, the folder synced): the next house reads
the state after one whole step, never half of one, and a kill between two writes costs at
most the step that was running, which the next house runs again. A state is one
scenario's: it keeps the resolved scenario's TOML, and a house started on it with another
scenario (another ``--days`` included) is refused in one line naming the first field that
differs.

What it holds (:class:`HouseState`): the last step run; the plant's true state after it
(fridge temperature, battery energy) and what it served over it; the command the plant
holds (with its lease, ``expires_at``, and the step it was for) and the newest command
heard; the sensors' fault state (their random streams and frozen readings), so a restarted
house reads as an uninterrupted one would; the grid switch (``house/grid/set``: up, down
or none, the scenario's timeline), so a restarted house keeps the grid it was set to even
where the broker lost the retained switch; and the last step's truth, which the next
house publishes again: the kill may have come between the write and its publication.
"""

from __future__ import annotations

import json
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from resilient_hems.config import ScenarioConfig, parse_config, to_toml
from resilient_hems.messages import Command, GridStatus, Served

FILENAME = "house.json"
"""The state's file name in the house's state folder."""

VERSION = 2
"""The format of :data:`FILENAME` this module writes; raise it with any change of it."""

HeldCommand = tuple[Command, pd.Timestamp]
"""A command and the start of the step it was computed for."""


class HouseStateError(ValueError):
    """A state folder the house cannot go on from (another scenario's, a file that is no
    house state): one line, saying what to do."""


@dataclass(frozen=True)
class HouseState:
    """The house after its step at ``last`` (module docstring); ``sensors`` is
    ``sim.faults.FaultySensors.snapshot``'s (None: no sensor faults)."""

    last: pd.Timestamp
    t_fr_c: float
    e_bat_wh: float
    served: Served | None
    held: HeldCommand | None  # what the plant holds (None: no command yet)
    heard: HeldCommand | None  # the newest command heard
    truth: dict[str, float | int]
    sensors: dict[str, Any] | None
    grid: GridStatus | None = None  # the grid switch heard (None: the scenario's timeline)


def scenario_difference(stored_toml: str, cfg: ScenarioConfig, where: str) -> str | None:
    """The first field in which the scenario kept as ``stored_toml`` (``config.to_toml``)
    differs from ``cfg``, as "section.key = A there, B here" (None: the same scenario);
    ``where`` names the file in a parse error."""
    before = parse_config(tomllib.loads(stored_toml), where).model_dump(mode="json")
    now = cfg.model_dump(mode="json")
    for section in now:
        for key in now[section]:
            if before[section].get(key) != now[section][key]:
                return (f"{section}.{key} = {json.dumps(before[section].get(key))} there, "
                        f"{json.dumps(now[section][key])} here")
    return None


def _command_doc(held: HeldCommand | None) -> dict[str, Any] | None:
    if held is None:
        return None
    cmd, time = held
    # Python's types: a plant's values may be numpy's, which JSON does not take
    doc = {"u_fr": int(cmd.u_fr), "u_s": int(cmd.u_s), "charge": int(cmd.charge),
           "rate": float(cmd.rate), "discharge": int(cmd.discharge),
           "expires_at": None if cmd.expires_at is None else cmd.expires_at.isoformat()}
    return {"time": time.isoformat(), "command": doc}


def _served_doc(served: Served | None) -> dict[str, Any] | None:
    if served is None:
        return None
    return {"fridge_on": int(served.fridge_on), "secondary_on": int(served.secondary_on),
            "charge_wh": float(served.charge_wh), "discharge_wh": float(served.discharge_wh),
            "battery_full": bool(served.battery_full)}


def _time(text: Any) -> pd.Timestamp:
    """A saved time, with the UTC offset it was saved with (the scenario's steps')."""
    time = pd.Timestamp(text)
    if time.tzinfo is None:
        raise ValueError(f"time {text!r} has no UTC offset")
    return time


def _command(doc: dict[str, Any] | None) -> HeldCommand | None:
    if doc is None:
        return None
    fields = dict(doc["command"])
    expires = fields.pop("expires_at")
    cmd = Command(**fields, expires_at=None if expires is None else _time(expires))
    return cmd, _time(doc["time"])


class HouseStateFolder:
    """``DIR/house.json`` of one scenario (made with its folder on the first save)."""

    def __init__(self, directory: Path | str, cfg: ScenarioConfig) -> None:
        self.directory = Path(directory)
        self.path = self.directory / FILENAME
        self.cfg = cfg
        self._toml = to_toml(cfg)

    def load(self) -> HouseState | None:
        """The state saved, None if there is none; a HouseStateError for another
        scenario's or a file that is not one."""
        if not self.path.exists():
            return None
        try:
            doc = json.loads(self.path.read_text(encoding="utf-8"))
            if doc.get("version") != VERSION:
                raise ValueError(f"version {doc.get('version')!r}, not {VERSION}")
            stored = doc["scenario_toml"]
        except (OSError, UnicodeDecodeError, ValueError, KeyError, AttributeError) as exc:
            raise self._not_a_state(exc) from None
        differs = scenario_difference(stored, self.cfg, str(self.path))
        if differs is not None:
            raise HouseStateError(f"{self.path} is the state of another scenario ({differs}): "
                                  "use another --state (or the same scenario)")
        try:
            served = doc["served"]
            return HouseState(
                last=_time(doc["time"]),
                t_fr_c=float(doc["t_fr_c"]), e_bat_wh=float(doc["e_bat_wh"]),
                served=None if served is None else Served(**served),
                held=_command(doc["held"]), heard=_command(doc["heard"]),
                truth=dict(doc["truth"]), sensors=doc["sensors"],
                grid=None if doc["grid"] is None else GridStatus(doc["grid"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise self._not_a_state(exc) from None

    def save(self, state: HouseState) -> None:
        """Replace the saved state with ``state``, whole or not at all (module docstring)."""
        doc = {"version": VERSION, "scenario_toml": self._toml,
               "time": state.last.isoformat(), "t_fr_c": float(state.t_fr_c),
               "e_bat_wh": float(state.e_bat_wh), "served": _served_doc(state.served),
               "held": _command_doc(state.held), "heard": _command_doc(state.heard),
               "truth": state.truth, "sensors": state.sensors,
               "grid": None if state.grid is None else GridStatus(state.grid).value}
        self.directory.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{FILENAME}.tmp")
        # Python's JSON writes a float so that it reads back the same number, and NaN (a
        # truth's unknown) as NaN: the file is read by this module alone
        with tmp.open("w", encoding="utf-8") as out:
            json.dump(doc, out, separators=(",", ":"))
            out.flush()
            os.fsync(out.fileno())
        tmp.replace(self.path)
        folder = os.open(self.directory, os.O_RDONLY)
        try:
            os.fsync(folder)  # the rename itself survives a power cut
        finally:
            os.close(folder)

    def _not_a_state(self, exc: BaseException) -> HouseStateError:
        why = " ".join(str(exc).split()) or type(exc).__name__
        return HouseStateError(f"{self.path} is not a house state ({why}): remove it to start "
                               "the house from the scenario's start")
