"""The simulated house's state folder (``service.house_state``, ``hems house --state``):
a house restored from it is the house that saved it (its plant, the commands it held and
heard, its sensors' faults), and a folder it cannot go on from is refused in one line.
The house killed and restarted over a broker: tests/service/test_serve.py."""

from __future__ import annotations

import json
import math
import threading
from dataclasses import astuple

import numpy as np
import pandas as pd
import pytest

from resilient_hems.config import ScenarioConfig
from resilient_hems.exogenous import build_exogenous
from resilient_hems.messages import Command, GridStatus
from resilient_hems.service.codec import GridSwitch, command_payload, grid_set_payload
from resilient_hems.service.house import House
from resilient_hems.service.house_state import FILENAME, HouseStateError, HouseStateFolder

# sensor faults on, so the sensors' random streams and frozen readings are state too
CFG = ScenarioConfig().updated(simulation={"days": 1.0}, faults={
    "sensor_noise_c": 0.3, "sensor_stale_rate": 0.3, "sensor_dropout_rate": 0.1, "seed": 5})


@pytest.fixture(scope="module")
def exo():
    return build_exogenous(CFG)


def _run(house: House, times: pd.DatetimeIndex, commands: bool = True) -> list[str]:
    """The steps at ``times``: each observed, commanded (every other step, so the lease
    and the own rule both show) and run; what each observation and truth was, as text."""
    seen = []
    for now in times:
        k = house.exo.times.get_loc(now)
        obs = house.sensors.observe(now)
        if commands and k % 2 == 0:
            lease = now + pd.Timedelta(seconds=600)
            house.hear("command", command_payload(
                Command(u_fr=k % 4 == 0, u_s=0, charge=1, expires_at=lease), now))
        _, values = house.pass_step(now, 0.0, threading.Event())
        # as JSON text: numpy's numbers and Python's alike, NaN equal to NaN
        seen.append(json.dumps([astuple(obs), sorted(values.items())], default=_plain))
    return seen


def _plain(value: object) -> object:
    """A numpy scalar as Python's, anything else as its text."""
    return value.item() if isinstance(value, np.generic) else str(value)


def test_a_house_restored_from_its_state_goes_on_as_the_one_that_saved_it(tmp_path, exo):
    times = exo.times[:40]
    whole = _run(House(CFG, exo), times)
    keep = HouseStateFolder(tmp_path, CFG)
    first = House(CFG, exo, keep)
    before = _run(first, times[:17])
    saved = keep.load()
    assert saved is not None and saved.last == times[16]
    assert (saved.t_fr_c, saved.e_bat_wh) == (first.plant.t_fr_c, first.plant.e_bat_wh)
    second = House(CFG, exo, HouseStateFolder(tmp_path, CFG))
    second.restore(saved)
    assert before + _run(second, times[17:]) == whole, "the restart changed nothing"


def test_a_command_heard_is_kept_before_it_is_acknowledged(tmp_path, exo):
    """Heard after the step's save (the next step's command, say): in the state at once,
    so a house killed before it ran the step runs it with that command."""
    keep = HouseStateFolder(tmp_path, CFG)
    house = House(CFG, exo, keep)
    _run(house, exo.times[:3], commands=False)
    now = exo.times[3]
    house.hear("command", command_payload(Command(u_fr=1, u_s=1), now))
    saved = keep.load()
    assert saved is not None and saved.last == exo.times[2]
    assert saved.heard == (Command(u_fr=1, u_s=1), now) and saved.held is None
    # killed then: the next house runs the step with it, without waiting for it again
    again = House(CFG, exo, HouseStateFolder(tmp_path, CFG))
    again.restore(saved)
    ran, _ = again.pass_step(now, 60.0, threading.Event())
    assert ran.command == Command(u_fr=1, u_s=1) and ran.own_rule == 0


def test_nan_truths_and_no_state_round_trip(tmp_path, exo):
    keep = HouseStateFolder(tmp_path / "new", CFG)
    assert keep.load() is None, "no folder: no state, none made"
    assert not (tmp_path / "new").exists()
    house = House(CFG, exo, keep)
    keep.save(house.snapshot(exo.times[0], {"t_fr_c": math.nan, "plant_own_rule": 1}))
    saved = keep.load()
    assert saved is not None and math.isnan(saved.truth["t_fr_c"])
    assert saved.truth["plant_own_rule"] == 1 and saved.served is None


def test_a_state_it_cannot_go_on_from_is_refused_in_one_line(tmp_path, exo):
    keep = HouseStateFolder(tmp_path, CFG)
    house = House(CFG, exo, keep)
    _run(house, exo.times[:2])
    two_days = CFG.updated(simulation={"days": 2.0})
    with pytest.raises(HouseStateError, match=r"another scenario \(simulation.days = 1.0 "
                                              r"there, 2.0 here\)"):
        HouseStateFolder(tmp_path, two_days).load()
    # version 1: before the grid switch was kept
    for junk in ("{not json", "[]", '{"version": 99}', '{"version": 1}', '{"version": 2}'):
        (tmp_path / FILENAME).write_text(junk)
        with pytest.raises(HouseStateError, match="is not a house state") as err:
            keep.load()
        assert "\n" not in str(err.value)


def test_the_grid_switch_acts_from_the_next_step_and_a_restarted_house_keeps_it(
        tmp_path, caplog):
    """``house/grid/set`` heard mid-step: that step keeps the grid it began with, the next
    starts with the switch's (observed and supplied); a malformed switch is logged and the
    grid stays; the switch is in the state at once, so a restarted house keeps it; the
    switch undone gives the scenario's timeline back."""
    # an always-on load (the controller's host), so every step with the grid draws on it
    up_all_day = CFG.updated(grid={"outage_start": "2017-09-12T00:00:00-05:00"},
                             loads={"always_on_w": 30.0})
    exo = build_exogenous(up_all_day)
    keep = HouseStateFolder(tmp_path, up_all_day)
    house = House(up_all_day, exo, keep)
    times = exo.times

    def step(house: House, k: int, heard: bytes | None = None) -> tuple[str, float]:
        """Step ``k`` begun and observed, ``heard`` on the switch mid-step, the step run:
        the grid observed and the grid energy drawn [Wh]."""
        house.begin_step(times[k])
        obs = house.sensors.observe(times[k])
        if heard is not None:
            house.hear_grid("hems/house/house/grid/set", heard)
        _, values = house.pass_step(times[k], 0.0, threading.Event())
        return GridStatus(obs.grid).value, values["grid_import_wh"]

    down = grid_set_payload(GridSwitch(GridStatus.DOWN))
    assert down == b'{"grid":"down"}'
    grid, drawn = step(house, 0)
    assert grid == "up" and drawn > 0, "the loads from the grid"
    assert step(house, 1, down)[0] == "up", "the step it was heard in keeps its grid"
    assert step(house, 2) == ("down", 0.0)
    for junk in (b'{"grid": "sideways"}', b"down", b'{"grid": 1}'):
        assert step(house, 3, junk)[0] == "down"
    assert caplog.text.count("rejected on hems/house/house/grid/set") == 3
    assert step(house, 4) == ("down", 0.0), "a malformed switch changed nothing"
    saved = keep.load()
    assert saved is not None and saved.grid is GridStatus.DOWN
    again = House(up_all_day, exo, HouseStateFolder(tmp_path, up_all_day))
    again.restore(saved)
    assert step(again, 5, b"") == ("down", 0.0)
    grid, drawn = step(again, 6)
    assert grid == "up" and drawn > 0, "the switch undone: the scenario's timeline"
    assert keep.load().grid is None
