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

With a state folder (``--state DIR``, ``service.house_state``) the house saves its state
after each step, before it publishes the step's truth, and a house started on the folder
goes on at the step after the last one saved, with that state: it publishes the last
step's truth again (the kill may have come between the save and the publication), then
its clock of the next step, which the service's time follows (``service.remote``). A
house killed mid-step runs that step again; time does not pass for a simulated house
that is not running, so the service, whose time the house's clock holds, misses no step.

The grid switch (``house/grid/set``, retained, so a restarted house hears it again; also
kept in the state folder) sets the house's grid, from its next step on, to up (the supply
``[grid] import_limit_w``) or down, whatever the scenario's ``[grid]`` timeline says; a
switch to none (``{}``, or the retained message deleted) gives the timeline back. It is
the demo's "pull the grid down": the service learns of it from the observation's ``grid``.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

import pandas as pd

from resilient_hems.config import ScenarioConfig
from resilient_hems.exogenous import Exogenous, build_exogenous, import_limit_wh
from resilient_hems.messages import Command, GridStatus, Served
from resilient_hems.service.codec import (
    HouseClock,
    Topics,
    clock_payload,
    observation_payload,
    parse_command,
    parse_grid_set,
    truth_payload,
    truth_values,
)
from resilient_hems.service.house_state import (
    HeldCommand,
    HouseState,
    HouseStateError,
    HouseStateFolder,
)
from resilient_hems.service.mqtt import MqttLink
from resilient_hems.sim.faults import FaultySensors
from resilient_hems.sim.loop import sensors_of
from resilient_hems.sim.plant import Plant, PlantStep, SimulatedPlant

log = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 10.0
"""How long a house or a service waits for the broker at start before it gives up [s]."""


# -------------------------------------------------------------------------- the house


@dataclass(frozen=True)
class HouseRun:
    """What a house run did: the steps it ran, and of them those it ran under its own
    rule (no command in force); ``resumed_after``: the last step of the state it went on
    from (None: it started at the scenario's start)."""

    steps: int
    own_rule_steps: int
    resumed_after: pd.Timestamp | None = None


class RestartablePlant(SimulatedPlant):
    """``sim.plant.SimulatedPlant`` whose state a house saves after each step and a
    restarted house restores (``service.house_state``): its true state, what it served over
    its last step (its meters' report, and its thermostat's memory of the compressor) and
    the command it holds. (It belongs in ``sim.plant``, which another change is editing.)"""

    @property
    def served(self) -> Served | None:
        """What the plant served over its last step (None: no step yet)."""
        return self._served

    def restore(self, t_fr_c: float, e_bat_wh: float, served: Served | None,
                held: Command | None) -> None:
        """Go on from a saved state: the plant as it was after the step saved."""
        self.t_fr_c, self.e_bat_wh, self._served, self._held = t_fr_c, e_bat_wh, served, held


class House:
    """The simulated house of one scenario: the plant, the newest command heard and the
    grid switch.

    :meth:`hear` is the MQTT link's handler of commands (paho's thread): it keeps the
    newest usable command by its ``time`` (an older or repeated one, a QoS 1 redelivery
    say, is ignored, so none is given to the plant twice); :meth:`hear_grid` that of the
    grid switch, which :meth:`begin_step` applies at the next step's start. :meth:`run` is
    the house's step loop.

    With ``keep`` (a state folder) the state is saved after each step and with each new
    command heard: paho acknowledges a QoS 1 message once the handler has returned, so a
    command the broker counts as delivered is on disk, and one a kill came before is
    delivered again to the next house (its session). So a house restarted mid-step runs
    the step again with the command the first one had for it."""

    def __init__(self, cfg: ScenarioConfig, exo: Exogenous,
                 keep: HouseStateFolder | None = None) -> None:
        self.cfg, self.exo, self.keep = cfg, exo, keep
        self.plant = RestartablePlant.of(cfg, exo)
        self.sensors: Plant = sensors_of(cfg, self.plant)
        self.tz = exo.times.tz
        # reentrant (Condition's default lock): a save under it takes a snapshot, which
        # takes it again
        self._heard = threading.Condition()
        self._newest: HeldCommand | None = None
        self._sent: HeldCommand | None = None  # the last command given to the plant
        self._saved: HouseState | None = None  # the state last saved (None: none yet)
        self._grid: GridStatus | None = None  # the grid switch heard (None: the timeline)
        self._timeline_wh = self.plant.grid_wh.copy()  # the scenario's, for a switch undone
        self._limit_wh = import_limit_wh(cfg)

    def snapshot(self, last: pd.Timestamp, truth: dict[str, float | int]) -> HouseState:
        """The house's state after its step at ``last``, whose truth is ``truth``."""
        with self._heard:
            heard, grid = self._newest, self._grid
        sensors = self.sensors.snapshot() if isinstance(self.sensors, FaultySensors) else None
        return HouseState(last=last, t_fr_c=self.plant.t_fr_c, e_bat_wh=self.plant.e_bat_wh,
                          served=self.plant.served, held=self._sent, heard=heard,
                          truth=truth, sensors=sensors, grid=grid)

    def restore(self, state: HouseState) -> None:
        """Go on from ``state`` (before the link hears anything: a command kept for the
        house by the broker while it was away is then compared with the one heard last)."""
        self.plant.restore(state.t_fr_c, state.e_bat_wh, state.served,
                           None if state.held is None else state.held[0])
        self._sent, self._newest, self._saved = state.held, state.heard, state
        self._grid = state.grid
        if isinstance(self.sensors, FaultySensors):
            self.sensors.restore(state.sensors or {})

    def _save(self, state: HouseState) -> None:
        """``state`` to the state folder (with ``_heard`` held: a step's save and a
        command's never interleave)."""
        assert self.keep is not None
        self._saved = state
        self.keep.save(state)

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
            if self.keep is not None and self._saved is not None:
                self._save(replace(self._saved, heard=got))  # before paho acknowledges it
            self._heard.notify_all()

    def hear_grid(self, topic: str, payload: bytes) -> None:
        """A message on ``house/grid/set``: the switch the next step starts with (saved
        before paho acknowledges it, as a command is); a malformed one is logged and
        ignored, the grid as it was."""
        got, reasons = parse_grid_set(payload)
        if got is None:
            log.warning("rejected on %s: %s", topic, "; ".join(reasons))
            return
        log.info("grid switch: %s from the next step on", "the scenario's timeline"
                 if got.grid is None else GridStatus(got.grid).value)
        with self._heard:
            self._grid = got.grid
            if self.keep is not None and self._saved is not None:
                self._save(replace(self._saved, grid=got.grid))

    def begin_step(self, now: pd.Timestamp) -> None:
        """The grid of the step at ``now``, before it is observed: the switch's if one was
        heard before the step began, else the scenario's timeline."""
        k = int(self.exo.times.get_loc(now))
        with self._heard:
            grid = self._grid
        self.plant.grid_wh[k] = (self._timeline_wh[k] if grid is None
                                 else self._limit_wh if grid is GridStatus.UP else 0.0)

    def _wait_command(self, now: pd.Timestamp, wait_s: float, stop: threading.Event) -> None:
        """Wait until a command for ``now`` (or later) is held, ``wait_s`` wall seconds at
        most; then give the plant the newest held, if it has not had it."""
        deadline = time.monotonic() + wait_s
        with self._heard:
            while ((self._newest is None or self._newest[1] < now) and not stop.is_set()
                   and (left := deadline - time.monotonic()) > 0):
                self._heard.wait(min(left, 0.05))
            newest = self._newest
        if newest is not None and (self._sent is None or newest[1] > self._sent[1]):
            self.plant.send(newest[0], now)
            self._sent = newest

    def pass_step(self, now: pd.Timestamp, command_wait_s: float, stop: threading.Event
                  ) -> tuple[PlantStep, dict[str, float | int]]:
        """The step at ``now``, once its observation is out: the command for it waited for
        (``command_wait_s`` at most), the step run under what the plant holds, the state
        saved; the step's truth and its simulation-only values."""
        self._wait_command(now, command_wait_s, stop)
        ran = self.plant.run_step(now)
        values = truth_values(ran)
        if self.keep is not None:
            with self._heard:
                self._save(self.snapshot(now, values))
        return ran, values

    def run(self, link: MqttLink, topics: Topics, steps: int, speed: float,
            command_wait_s: float, stop: threading.Event, resumed: HouseState | None = None
            ) -> HouseRun:
        """Run the first ``steps`` steps of the scenario at ``speed`` times the wall clock
        (module docstring), from the step after ``resumed``'s (restored) if given; ``stop``
        ends the run at the next step, or in a wait."""
        step_s = self.cfg.simulation.step_s
        step_wall_s = step_s / speed
        own = done = 0
        truth = topics.house_truth
        times = self.exo.times[:steps]
        if resumed is not None:
            link.publish(truth, truth_payload(resumed.last, resumed.truth), qos=1)
            times = times[times > resumed.last]
        for now in times:
            if stop.is_set():
                break
            started = time.monotonic()
            self.begin_step(now)
            link.publish(topics.house_clock, clock_payload(HouseClock(now, step_s, speed)),
                         qos=1, retain=True)
            link.publish(topics.house_state, observation_payload(self.sensors.observe(now)),
                         qos=1)
            ran, values = self.pass_step(now, command_wait_s, stop)
            link.publish(truth, truth_payload(now, values), qos=1)
            own += ran.own_rule
            done += 1
            stop.wait(max(0.0, started + step_wall_s - time.monotonic()))
        return HouseRun(done, own, None if resumed is None else resumed.last)


def default_command_wait_s(step_s: int, speed: float) -> float:
    """Half the step's wall length at ``speed`` [s]: the service's other half is for a
    command that comes late, which the house then holds for the next step."""
    return 0.5 * step_s / speed


def client_id(topics: Topics, role: str) -> str:
    """The fixed MQTT client id of one role (``house``, ``service``) of a house: fixed, so
    the broker keeps its session (and the QoS 1 messages sent to it) across restarts."""
    return f"hems-{topics.house_id}-{role}"



def run_house(cfg: ScenarioConfig, url: str, *, speed: float = 1.0, house_id: str = "house",
              command_wait_s: float | None = None, stop: threading.Event | None = None,
              state_dir: Path | None = None) -> HouseRun:
    """Run the house of the resolved scenario ``cfg`` (all its ``simulation.days``) against
    the broker at ``url``: online while it runs, offline (its last will, or said on the way
    out) after. With ``state_dir``, its state is kept there after each step and a house
    started on it goes on from it (module docstring). A ValueError for a bad URL or house
    id, ``house_state.HouseStateError`` for a state folder it cannot go on from,
    TimeoutError or ``mqtt.MqttError`` when the broker cannot be reached or refuses it."""
    if not speed > 0:
        raise ValueError(f"--speed must be > 0, not {speed}")
    step_s = cfg.simulation.step_s
    wait_s = default_command_wait_s(step_s, speed) if command_wait_s is None else command_wait_s
    if not wait_s >= 0:
        raise ValueError(f"--command-wait-s must be >= 0, not {wait_s}")
    topics = Topics(house_id)
    keep = None if state_dir is None else HouseStateFolder(state_dir, cfg)
    resumed = None if keep is None else keep.load()  # refused before anything is built
    house = House(cfg, build_exogenous(cfg), keep)
    if resumed is not None:
        if resumed.last not in house.exo.times[:cfg.simulation.n_steps]:
            raise HouseStateError(f"{keep.path}: its last step {resumed.last} is not one of "
                                  "the scenario's: remove it to start from the scenario's start")
        try:
            house.restore(resumed)
        except (KeyError, TypeError, ValueError) as exc:
            raise HouseStateError(f"{keep.path}: not a house state ({exc!r}): remove it to "
                                  "start from the scenario's start") from None

    def hear(topic: str, payload: bytes) -> None:
        (house.hear_grid if topic == topics.house_grid_set else house.hear)(topic, payload)

    with MqttLink(url, client_id=client_id(topics, "house"),
                  availability_topic=topics.house_availability,
                  subscriptions=(topics.command, topics.house_grid_set),
                  on_message=hear) as link:
        link.wait_connected(CONNECT_TIMEOUT_S)
        return house.run(link, topics, cfg.simulation.n_steps, speed, wait_s,
                         threading.Event() if stop is None else stop, resumed)
