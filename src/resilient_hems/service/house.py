"""``hems house``: the scenario's simulated house as its own process, over MQTT (SERVICE.md,
"One step"), so the service is tested against a house it cannot reach into.

The house is the plant ``hems simulate`` runs (``sim.plant.SimulatedPlant`` of the resolved
scenario, behind ``sim.faults.FaultySensors`` when the scenario has sensor faults: they
are the house's sensors), driven by its own clock: at each step it publishes
``house/clock`` (retained) and ``house/state``, waits at most ``command_wait_s`` (wall)
for a command for the step, lets the step pass under what it holds (the plant's lease:
the newest command, until it expires, then its own rule), publishes the step's truth on
``house/truth`` for the service's record, and sleeps to the step's wall end. So at any
speed the house, not the service, is the time: a service that is slow or away costs the
house its commands, never its steps.

The truth's codec is here, beside its only sender; the service reads it with
:func:`parse_truth`.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import pandas as pd

from resilient_hems.config import ScenarioConfig
from resilient_hems.exogenous import Exogenous, build_exogenous
from resilient_hems.messages import (
    Command,
    Decision,
    DecisionSource,
    StateEstimate,
    StateSource,
)
from resilient_hems.service.codec import (
    HouseClock,
    Topics,
    clock_payload,
    observation_payload,
    parse_command,
)
from resilient_hems.service.mqtt import MqttLink
from resilient_hems.sim.loop import sensors_of
from resilient_hems.sim.plant import Plant, PlantStep, SimulatedPlant
from resilient_hems.sim.record import DTYPES, NO_PV_FORECAST, SIM_ONLY, Col, step_record

log = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 10.0
"""How long a house or a service waits for the broker at start before it gives up [s]."""


def truth_topic(topics: Topics) -> str:
    """``house/truth`` of ``topics``' house (``codec.Topics`` has no field for it yet)."""
    return f"{topics.prefix}/house/truth"


# -------------------------------------------------------------------- the truth's codec

_NAN = float("nan")
_PLACEHOLDER_ESTIMATE = StateEstimate(_NAN, _NAN, _NAN, _NAN, StateSource.UNSEEN,
                                      StateSource.UNSEEN)
_PLACEHOLDER_DECISION = Decision(Command(0, 0), DecisionSource.SAFE_DEFAULT)
_SIM_AT = [(i, c) for i, c in enumerate(Col) if c in SIM_ONLY]


def truth_values(step: PlantStep) -> dict[str, float | int]:
    """The simulation-only columns of the step record of ``step``, by column name: taken
    from ``sim.record.step_record`` itself, so the service's record holds exactly what the
    in-process loop's does."""
    record = step_record(None, _PLACEHOLDER_ESTIMATE, NO_PV_FORECAST, _PLACEHOLDER_DECISION,
                         step)
    return {c.value: int(record[i]) if DTYPES[c] == "int64" else float(record[i])
            for i, c in _SIM_AT}


def truth_payload(time: pd.Timestamp, values: dict[str, float | int]) -> bytes:
    """``house/truth``: the step's start and its simulation-only values (NaN: null)."""
    doc: dict[str, Any] = {"time": pd.Timestamp(time).isoformat()}
    doc |= {k: (v if isinstance(v, int) or math.isfinite(v) else None)
            for k, v in values.items()}
    return json.dumps(doc, allow_nan=False, separators=(",", ":")).encode()


def parse_truth(payload: bytes, tz: Any = None
                ) -> tuple[tuple[pd.Timestamp, dict[str, float | int]] | None, list[str]]:
    """The step's start and its simulation-only values from ``house/truth``; None, with
    the reasons, when the payload is not one (its time unusable, a value of the wrong
    type). A column left out stays unknown; other keys are ignored."""
    try:
        doc = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        return None, [f"not JSON: {type(exc).__name__}"]
    if not isinstance(doc, dict):
        return None, ["not a JSON object"]
    try:
        stamp = datetime.fromisoformat(doc.get("time"))
        if stamp.utcoffset() is None:
            return None, ["time: no UTC offset"]
        when = pd.Timestamp(stamp)
    except (TypeError, ValueError):
        return None, [f"time: not an ISO 8601 time: {str(doc.get('time'))[:40]!r}"]
    values: dict[str, float | int] = {}
    reasons = []
    for c in SIM_ONLY:
        if c.value not in doc or doc[c.value] is None:
            continue
        v = doc[c.value]
        whole = DTYPES[c] == "int64"
        if isinstance(v, bool) or not isinstance(v, int if whole else int | float):
            reasons.append(f"{c.value}: wrong type ({type(v).__name__})")
        else:
            values[c.value] = int(v) if whole else float(v)
    if reasons:
        return None, reasons
    return (when if tz is None else when.tz_convert(tz), values), []


# -------------------------------------------------------------------------- the house


@dataclass(frozen=True)
class HouseRun:
    """What a house run did: the steps it ran, and of them those it ran under its own
    rule (no command in force)."""

    steps: int
    own_rule_steps: int


class House:
    """The simulated house of one scenario: the plant, and the newest command heard.

    :meth:`hear` is the MQTT link's handler (paho's thread): it keeps the newest usable
    command by its ``time`` (an older or repeated one, a QoS 1 redelivery say, is ignored,
    so none is given to the plant twice). :meth:`run` is the house's step loop."""

    def __init__(self, cfg: ScenarioConfig, exo: Exogenous) -> None:
        self.cfg, self.exo = cfg, exo
        self.plant = SimulatedPlant.of(cfg, exo)
        self.sensors: Plant = sensors_of(cfg, self.plant)
        self.tz = exo.times.tz
        self._heard = threading.Condition()
        self._newest: tuple[Command, pd.Timestamp] | None = None
        self._sent: pd.Timestamp | None = None  # the time of the last command sent to the plant

    def hear(self, topic: str, payload: bytes) -> None:
        """A message on ``command``: kept if it is newer than every one before."""
        got, reasons = parse_command(payload, self.tz)
        if got is None:
            log.warning("rejected on %s: %s", topic, "; ".join(reasons))
            return
        with self._heard:
            if self._newest is not None and got[1] <= self._newest[1]:
                log.info("command for %s ignored: not newer than the one for %s", got[1],
                         self._newest[1])
                return
            self._newest = got
            self._heard.notify_all()

    def _wait_command(self, now: pd.Timestamp, wait_s: float, stop: threading.Event) -> None:
        """Wait until a command for ``now`` (or later) is held, ``wait_s`` wall seconds at
        most; then give the plant the newest held, if it has not had it."""
        deadline = time.monotonic() + wait_s
        with self._heard:
            while ((self._newest is None or self._newest[1] < now) and not stop.is_set()
                   and (left := deadline - time.monotonic()) > 0):
                self._heard.wait(min(left, 0.05))
            newest = self._newest
        if newest is not None and (self._sent is None or newest[1] > self._sent):
            self.plant.send(newest[0], now)
            self._sent = newest[1]

    def run(self, link: MqttLink, topics: Topics, steps: int, speed: float,
            command_wait_s: float, stop: threading.Event) -> HouseRun:
        """Run the first ``steps`` steps of the scenario at ``speed`` times the wall clock
        (module docstring); ``stop`` ends the run at the next step, or in a wait."""
        step_s = self.cfg.simulation.step_s
        step_wall_s = step_s / speed
        own = done = 0
        truth = truth_topic(topics)
        for now in self.exo.times[:steps]:
            if stop.is_set():
                break
            started = time.monotonic()
            link.publish(topics.house_clock, clock_payload(HouseClock(now, step_s, speed)),
                         qos=1, retain=True)
            link.publish(topics.house_state, observation_payload(self.sensors.observe(now)),
                         qos=1)
            self._wait_command(now, command_wait_s, stop)
            ran = self.plant.run_step(now)
            link.publish(truth, truth_payload(now, truth_values(ran)), qos=1)
            own += ran.own_rule
            done += 1
            stop.wait(max(0.0, started + step_wall_s - time.monotonic()))
        return HouseRun(done, own)


def default_command_wait_s(step_s: int, speed: float) -> float:
    """Half the step's wall length at ``speed`` [s]: the service's other half is for a
    command that comes late, which the house then holds for the next step."""
    return 0.5 * step_s / speed


def client_id(topics: Topics, role: str) -> str:
    """The fixed MQTT client id of one role (``house``, ``service``) of a house: fixed, so
    the broker keeps its session (and the QoS 1 messages sent to it) across restarts."""
    return f"hems-{topics.house_id}-{role}"



def run_house(cfg: ScenarioConfig, url: str, *, speed: float = 1.0, house_id: str = "house",
              command_wait_s: float | None = None, stop: threading.Event | None = None
              ) -> HouseRun:
    """Run the house of the resolved scenario ``cfg`` (all its ``simulation.days``) against
    the broker at ``url``: online while it runs, offline (its last will, or said on the way
    out) after. A ValueError for a bad URL or house id, TimeoutError or
    ``mqtt.MqttError`` when the broker cannot be reached or refuses it."""
    if not speed > 0:
        raise ValueError(f"--speed must be > 0, not {speed}")
    step_s = cfg.simulation.step_s
    wait_s = default_command_wait_s(step_s, speed) if command_wait_s is None else command_wait_s
    if not wait_s >= 0:
        raise ValueError(f"--command-wait-s must be >= 0, not {wait_s}")
    topics = Topics(house_id)
    house = House(cfg, build_exogenous(cfg))
    with MqttLink(url, client_id=client_id(topics, "house"),
                  availability_topic=topics.house_availability,
                  subscriptions=(topics.command,), on_message=house.hear) as link:
        link.wait_connected(CONNECT_TIMEOUT_S)
        return house.run(link, topics, cfg.simulation.n_steps, speed, wait_s,
                         threading.Event() if stop is None else stop)
