"""The plant: the simulated truth that applied commands act on, paper eqs. (13)-(17).

The contract (:class:`Plant`) is one a real house can keep: ``observe(now)`` gives the
readings at a step's start (``messages.Observation``, keyed by time, with what was served
over the step before), ``apply(command, now)`` hands over the step's command and returns
only its receipt (``messages.Ack``); what the command did arrives in the next observation.
The simulated house's receipt (:class:`SimulatedAck`) also carries the step's truth
(:class:`PlantStep`) for the simulation-only columns of the step record; the loop gives it
to the record and to nothing on the controller side.

A command is a lease (``Command.expires_at``): the simulated house holds the last command
it received and carries it out at every step that starts before it expires; from then on,
until a new one arrives, it follows its own rule, as a device that stops hearing from its
controller does: the fridge on its own dead-band thermostat (the baseline's rule,
``control.baseline.thermostat``, on the fridge's band and its true temperature), the
secondary circuit shed, the charge controller charging at its normal rate.

Three choices the paper leaves open are made here and documented in REPRODUCTION.md:

* The battery sits on the DC bus, so whenever the house draws more than PV delivers the
  battery supplies the deficit if it can (a charge controller cannot stop that without
  disconnecting the loads); the paper's discharge command ``d`` therefore gates nothing
  and is only recorded. The charge command ``c`` and the rate ``x_bat`` gate charging.
* When PV plus the battery cannot meet the commanded loads (a *shortfall*), the rule is
  ``config.simulation.shortfall``: ``brownout`` drops the whole AC bus for the step (what
  an inverter at its low-voltage disconnect does, and exactly the paper's baseline rule of
  energising the loads only if the combined demand is covered), ``shed_secondary`` sheds
  the secondary circuit first and keeps the fridge if that alone can be supplied.
* Fridge door openings (``[faults] door_openings_per_day``, seeded, between 07:00 and
  22:00) are a disturbance the controller's models do not know: each adds
  ``door_opening_heat_j / C_fr`` to the fridge's temperature at the end of its step (a
  pulse: an opening lasts seconds, a step minutes).
* Whether the fridge *could* have had power in a step (``fridge_power_available``, what
  the food-safety CDC rule counts, :mod:`resilient_hems.food_safety`) is decided whatever
  was commanded: not when the AC bus was down (a brown-out shortfall), nor when PV plus
  what the battery can deliver would not have run the compressor alone (so a fridge shed
  in a shortfall had none). A controller that keeps the fridge idle with that energy
  there has chosen to; the fridge had power to hand.

The grid (``[grid]``, ``exogenous.GridTimeline``): while it is up it can supply up to
``import_limit_w`` a step at the DC bus, like the PV (the loads still pass the inverter):
the supply is PV plus that. The loads take it first, PV before the grid; the battery
charges from what is left at its charge limit (as commanded), so the grid imports only
what the loads and the charge need beyond the PV (``StepResult.grid_import_wh``); a deficit
still falls to the battery. Per step::

    pv_used + grid_import + discharge = house_load + charge,   pv_used + pv_spilled = pv

The house's observation says whether the grid is up (``Observation.grid``). With the grid
down (every step of a run without ``[grid] outage_start``) the grid adds exactly nothing,
and every number is what it was before the grid existed here.

The always-on load (``[loads] always_on_w``: the controller's host, the router) is on the
AC bus and no command switches it: the plant serves it whenever the bus is up, and it is
the last load shed (after the secondary circuit and the fridge, under ``shed_secondary``;
a brown-out drops the whole bus, it too). ``house_load_wh`` includes it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pandas as pd

from resilient_hems.config import ScenarioConfig, Shortfall
from resilient_hems.control.baseline import thermostat
from resilient_hems.exogenous import Exogenous
from resilient_hems.messages import Ack, Command, GridStatus, Observation, Served
from resilient_hems.models.battery import (
    BatteryParams,
    battery_params,
    charge_wh,
    discharge_wh,
    next_energy_wh,
)
from resilient_hems.models.doors import door_openings_c
from resilient_hems.models.fridge import FridgeDynamics, fridge_dynamics, next_temperature_c


@dataclass(frozen=True)
class PlantParams:
    """Everything the plant needs for one step: the same component parameter objects the
    controller model holds, the inverter, the shortfall rule, the band of the fridge's own
    thermostat [degC] and the step's length [s]."""

    fridge: FridgeDynamics
    battery: BatteryParams  # normal charge limit per step; fast = x_bat times it
    eta_inverter: float
    shortfall: Shortfall
    t_low_c: float  # the fridge's own thermostat: off at or below [degC]
    t_high_c: float  # on at or above [degC]
    step_s: float
    always_on_wh: float = 0.0  # the always-on AC load's energy a step (``[loads]``) [Wh]


def plant_params(cfg: ScenarioConfig) -> PlantParams:
    """The plant of a scenario."""
    step = cfg.simulation.step_s
    return PlantParams(
        fridge=fridge_dynamics(cfg.fridge, step),
        battery=battery_params(cfg.battery, step),
        eta_inverter=cfg.inverter.efficiency,
        shortfall=cfg.simulation.shortfall,
        t_low_c=cfg.fridge.t_low_c,
        t_high_c=cfg.fridge.t_high_c,
        step_s=step,
        always_on_wh=cfg.loads.always_on_w * step / 3600.0,
    )


@dataclass(frozen=True)
class StepResult:
    """State after the step and every energy flow during it [Wh]."""

    t_fr_c: float
    e_bat_wh: float
    fridge_on: int  # compressor actually powered
    secondary_on: int
    shortfall: int  # the commanded loads could not all be supplied
    # the fridge could have had power: the AC bus up and the energy for it alone there
    fridge_power_available: int
    house_load_wh: float  # DC energy drawn by the inverter, (E_fr + E_s + E_ao)/eta_inv
    pv_used_wh: float
    pv_spilled_wh: float
    charge_wh: float
    discharge_wh: float
    grid_import_wh: float = 0.0  # energy drawn from the grid (0 while it is down)
    always_on_wh: float = 0.0  # AC energy served to the always-on load


@dataclass(frozen=True)
class PlantStep:
    """The simulator's truth of one step (what no house can report at once): its true
    state at the start, the step's exogenous inputs and the result; ``fridge_energy_wh``
    is the energy the compressor drew; ``command``, what the house carried out: the
    command it held, or its own rule's (``own_rule`` 1: the one it held had expired)."""

    t_fr_c: float
    e_bat_wh: float
    t_house_c: float
    pv_potential_wh: float
    secondary_demand_wh: float
    fridge_energy_wh: float
    result: StepResult
    command: Command
    own_rule: int = 0


@dataclass(frozen=True)
class SimulatedAck(Ack):
    """The simulated house's receipt: an :class:`~resilient_hems.messages.Ack` that also
    carries the step's truth, for the simulation-only columns of the step record only."""

    truth: PlantStep | None = None


class Plant(Protocol):
    """A house the loop can run: the simulated one here, a real one behind MQTT later."""

    def observe(self, now: pd.Timestamp) -> Observation:
        """The measurements at the start of the step beginning at ``now``, and what was
        served over the step before."""
        ...

    def apply(self, command: Command, now: pd.Timestamp) -> Ack:
        """Hand ``command`` to the house for the step beginning at ``now``; its receipt
        (what the command did arrives in the next observation)."""
        ...


FULL_TOL_WH = 1e-6
"""A battery within this of its upper limit is full, as its charge controller reports [Wh]."""


class SimulatedPlant:
    """The plant model driven by the exogenous truth; its sensors read the true state, its
    thermometer the house's indoor air, its PV meter the PV potential; the grid as the
    scenario's timeline says (``exo.grid``).

    :meth:`apply` is :meth:`send` (the house takes the command) then :meth:`run_step`
    (the step passes under what the house holds): a simulation's time moves as the loop
    goes. A caller that sends nothing in a step calls :meth:`run_step` alone."""

    def __init__(self, params: PlantParams, exo: Exogenous, t_fr0_c: float, e_bat0_wh: float,
                 door_gain_c: np.ndarray | None = None):
        self.params, self.exo = params, exo
        self.door_gain_c = np.zeros(len(exo.times)) if door_gain_c is None else door_gain_c
        self.t_fr_c, self.e_bat_wh = t_fr0_c, e_bat0_wh
        self._k = 0
        self._served: Served | None = None
        self._held: Command | None = None  # the last command received (None: none yet)
        self._to_w = 3600.0 / params.step_s  # Wh per step -> W
        self.grid_wh = exo.grid.supply_wh(exo.times)  # what the grid can supply a step
        # the steps' starts as UTC nanoseconds: a Timestamp boxed out of the index at every
        # call was about 4 % of an MPC week's loop
        self._starts_ns = exo.times.as_unit("ns").asi8

    @classmethod
    def of(cls, cfg: ScenarioConfig, exo: Exogenous) -> SimulatedPlant:
        """The plant of a scenario, in its initial state."""
        return cls(plant_params(cfg), exo, cfg.fridge.initial_temp_c,
                   cfg.battery.initial_energy_wh, door_openings_c(cfg, exo.times))

    def _step(self, now: pd.Timestamp) -> int:
        k = self._k
        if k >= len(self._starts_ns) or self._starts_ns[k] != now.value:
            k = int(self.exo.times.get_loc(now))
        return k

    def observe(self, now: pd.Timestamp) -> Observation:
        k, exo = self._step(now), self.exo
        pv_last = exo.pv_wh[k - 1] if k else float("nan")
        return Observation(time=now, t_fr_c=self.t_fr_c, e_bat_wh=self.e_bat_wh,
                           pv_last_wh=pv_last, served=self._served,
                           grid=GridStatus.UP if self.grid_wh[k] > 0 else GridStatus.DOWN,
                           t_house_c=float(exo.t_house_c[k]),
                           pv_w=float(pv_last) * self._to_w)

    def apply(self, command: Command, now: pd.Timestamp) -> SimulatedAck:
        """:meth:`send`, then :meth:`run_step`: the receipt, with the step's truth."""
        self.send(command, now)
        return SimulatedAck(command, now, truth=self.run_step(now))

    def send(self, command: Command, now: pd.Timestamp) -> Ack:
        """The house takes ``command`` (sent at ``now``) and holds it until a newer one."""
        self._held = command
        return Ack(command, now)

    def run_step(self, now: pd.Timestamp) -> PlantStep:
        """The step beginning at ``now`` passes: under the command held, if it has not
        expired by ``now``, else under the house's own rule (:meth:`own_rule`)."""
        k, exo, p = self._step(now), self.exo, self.params
        cmd, own = self._held, 0
        if cmd is None or (cmd.expires_at is not None and now >= cmd.expires_at):
            cmd, own = self.own_rule(), 1
        res = plant_step(self.t_fr_c, self.e_bat_wh, cmd, exo.pv_wh[k], exo.t_house_c[k],
                         exo.secondary_wh[k], p, self.door_gain_c[k], self.grid_wh[k])
        done = PlantStep(t_fr_c=self.t_fr_c, e_bat_wh=self.e_bat_wh, t_house_c=exo.t_house_c[k],
                         pv_potential_wh=exo.pv_wh[k], secondary_demand_wh=exo.secondary_wh[k],
                         fridge_energy_wh=res.fridge_on * p.fridge.energy_on_wh, result=res,
                         command=cmd, own_rule=own)
        self.t_fr_c, self.e_bat_wh, self._k = res.t_fr_c, res.e_bat_wh, k + 1
        self._served = Served(res.fridge_on, res.secondary_on, res.charge_wh, res.discharge_wh,
                              battery_full=res.e_bat_wh >= p.battery.e_hi_wh - FULL_TOL_WH)
        return done

    def own_rule(self) -> Command:
        """What the house does with no command in force: the fridge on its own dead-band
        thermostat (the baseline's rule on the fridge's band, from its true temperature and
        whether the compressor ran the step before), the secondary circuit shed, normal
        charging from any surplus."""
        p = self.params
        was_on = 0 if self._served is None else self._served.fridge_on
        return Command(u_fr=thermostat(self.t_fr_c, was_on, p.t_low_c, p.t_high_c), u_s=0,
                       charge=1, rate=1.0, discharge=1)


def _served(cmd: Command, secondary_wh: float, p: PlantParams) -> tuple[int, int, float]:
    load = (cmd.u_fr * p.fridge.energy_on_wh + cmd.u_s * secondary_wh
            + p.always_on_wh) / p.eta_inverter
    return cmd.u_fr, cmd.u_s, load


def plant_step(
    t_fr_c: float,
    e_bat_wh: float,
    cmd: Command,
    pv_wh: float,
    t_house_c: float,
    secondary_wh: float,
    p: PlantParams,
    door_gain_c: float = 0.0,
    grid_wh: float = 0.0,
) -> StepResult:
    """Advance the plant one step under ``cmd`` with PV potential ``pv_wh`` and
    ``grid_wh`` the grid can supply (0: down); the door's openings add ``door_gain_c`` to
    the fridge at the step's end."""
    b = p.battery
    supply = pv_wh + grid_wh  # with the grid down, exactly pv_wh
    available = supply + discharge_wh(
        float("inf"), e_bat_wh, b.e_lo_wh, b.discharge_limit_wh, b.eta_discharge
    )
    fr, s, load = _served(cmd, secondary_wh, p)
    short = int(load > available + 1e-9)
    bus_down = short and p.shortfall is Shortfall.BROWNOUT
    # the always-on load takes its share before the compressor can run
    fridge_alone_wh = (p.fridge.energy_on_wh + p.always_on_wh) / p.eta_inverter
    could_run = int(not bus_down and fridge_alone_wh <= available + 1e-9)
    always_on = p.always_on_wh
    if short:
        keep_fridge = p.shortfall is Shortfall.SHED_SECONDARY
        fr, s, load = _served(Command(u_fr=cmd.u_fr * keep_fridge, u_s=0), secondary_wh, p)
        if load > available + 1e-9:
            fr, load = 0, p.always_on_wh / p.eta_inverter
        if bus_down or load > available + 1e-9:
            load, always_on = 0.0, 0.0
    if supply >= load:
        # a brown-out leaves the charge controller working: PV still charges at normal rate
        charging = cmd.charge or short
        rate = max(cmd.rate, 1.0)
        c = charge_wh(supply - load, e_bat_wh, b.e_hi_wh, rate * b.charge_limit_wh,
                      b.eta_charge)
        c *= charging
        d = 0.0
        # PV first, the grid for the rest: a step that imports uses all its PV (the grid
        # down imports exactly nothing, and pv_used is what it always was)
        grid = min(grid_wh, max(load + c - pv_wh, 0.0))
        pv_used = pv_wh if grid > 0 else load + c
    else:
        c = 0.0
        grid = grid_wh
        d = discharge_wh(load - pv_wh - grid_wh, e_bat_wh, b.e_lo_wh, b.discharge_limit_wh,
                         b.eta_discharge)
        pv_used = pv_wh
    return StepResult(
        t_fr_c=float(next_temperature_c(t_fr_c, fr, t_house_c, p.fridge)) + door_gain_c,
        e_bat_wh=next_energy_wh(e_bat_wh, c, d, b.eta_charge, b.eta_discharge),
        fridge_on=fr,
        secondary_on=s,
        shortfall=short,
        fridge_power_available=could_run,
        house_load_wh=load,
        pv_used_wh=pv_used,
        pv_spilled_wh=pv_wh - pv_used,
        charge_wh=c,
        discharge_wh=d,
        grid_import_wh=grid,
        always_on_wh=always_on,
    )
