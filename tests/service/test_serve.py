"""The service and the simulated house as two processes over a real mosquitto
(tests/service/conftest.py): one simulated day gives the commands and metrics of the
in-process simulation; a service killed with kill -9 and restarted resumes from its log
(one row per step, the steps it was away missed) while the house followed its own rule;
the grid's outage (issue 20): normal mode while the grid is up, the MPC once the house's
grid switch pulls it down, a storm watch that has the MPC plan with the grid until the
outage, a house restarted that keeps its grid switch; and the user's mistakes are one
line, exit code 2."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import sqlite3
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import resilient_hems
from resilient_hems.cli import app
from resilient_hems.config import load_config
from resilient_hems.exogenous import build_exogenous
from resilient_hems.messages import GridStatus
from resilient_hems.service.codec import (
    ONLINE,
    GridSwitch,
    StormWatch,
    Topics,
    grid_set_payload,
    parse_observation,
    storm_watch_payload,
)
from resilient_hems.service.house import House
from resilient_hems.service.house_state import HouseStateFolder
from resilient_hems.service.log import FILENAME, MISSED_ERROR, ServiceLog
from resilient_hems.service.mqtt import MqttLink
from resilient_hems.service.serve import keep_scenario
from resilient_hems.sim.record import Col
from resilient_hems.studies.scenario import resolve_scenario, run_scenario

DAY_STEPS = 144
SPEED_DAY = 4000.0  # a 600-s step in 0.15 s: a day in 21.6 s
RUN_TIMEOUT_S = 60.0
LOCKSTEP_WAIT_S = 5.0
ENV = {**os.environ, "PYTHONPATH": str(Path(resilient_hems.__file__).parents[1])}
TIMING = ("solve_time_s",)  # wall-clock measurements: they differ between any two runs


def _config(folder: Path, days: float = 1.0) -> Path:
    path = folder / f"days{days:g}.toml"
    path.write_text(f"[simulation]\ndays = {days}\n")
    return path


def _hems(folder: Path, name: str, *args: str) -> subprocess.Popen[bytes]:
    """``hems ARGS`` as its own process, its output in ``folder/name.out``."""
    out = (folder / f"{name}.out").open("ab")
    return subprocess.Popen([sys.executable, "-m", "resilient_hems.cli", *args], env=ENV,
                            stdout=out, stderr=subprocess.STDOUT)


def _output(folder: Path, name: str) -> str:
    return (folder / f"{name}.out").read_text()


def _serve(folder: Path, url: str, config: Path, state: Path, house_id: str,
           controller: str, steps: int, name: str, *extra: str) -> subprocess.Popen[bytes]:
    return _hems(folder, name, "serve", "--config", str(config), "--broker", url,
                 "--state", str(state), "--house-id", house_id, "--controller", controller,
                 "--stop-after-steps", str(steps), *extra)


def _status_json(folder: Path, name: str, timeout_s: float = 20.0) -> dict:
    """The status page's data, from the port the service named, once it has a step."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = re.search(r"status page on (http://\S+/)", _output(folder, name))
        if found:
            with urllib.request.urlopen(found.group(1) + "status.json", timeout=5) as res:
                data = json.load(res)
            if data.get("status") == "running":
                return data
        time.sleep(0.1)
    pytest.fail(f"no status page with a step:\n{_output(folder, name)}")


def _house(folder: Path, url: str, config: Path, house_id: str, speed: float,
           *extra: str) -> subprocess.Popen[bytes]:
    return _hems(folder, f"house_{house_id}", "house", "--config", str(config), "--broker",
                 url, "--house-id", house_id, "--speed", f"{speed:g}", *extra)


def _wait_online(url: str, house_ids: list[str], timeout_s: float = 30.0) -> None:
    """Until the services of ``house_ids`` say ``online`` (published after they
    subscribed, so a house started then is heard from its first step)."""
    topics = {Topics(h).service_availability: h for h in house_ids}
    seen: set[str] = set()

    def hear(topic: str, payload: bytes) -> None:
        if payload == ONLINE:
            seen.add(topics[topic])

    with MqttLink(url, client_id="test-watcher", availability_topic="test/watcher",
                  subscriptions=tuple(topics), on_message=hear, session_expiry_s=0) as link:
        link.wait_connected(5.0)
        deadline = time.monotonic() + timeout_s
        while seen != set(house_ids):
            assert time.monotonic() < deadline, f"services not online: {set(house_ids) - seen}"
            time.sleep(0.05)


def _finish(proc: subprocess.Popen[bytes], folder: Path, name: str) -> str:
    try:
        rc = proc.wait(RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail(f"{name} did not end:\n{_output(folder, name)[-3000:]}")
    text = _output(folder, name)
    assert rc == 0, f"{name} exited {rc}:\n{text[-3000:]}"
    assert "Traceback" not in text and "ERROR" not in text, text[-3000:]
    return text


def test_a_day_over_mqtt_commands_and_scores_as_the_in_process_simulation(
        tmp_path, nodelay_broker):
    """Baseline and MPC side by side (two houses, two services, one broker): each log is
    the in-process simulation's time series, column by column but for the solve's wall
    time, and its metrics.json its metrics. Each house waits up to LOCKSTEP_WAIT_S for a
    step's command, longer than the step: on a busy machine a late command slows the day
    instead of changing it (the service's time waits for the house's)."""
    config = _config(tmp_path)
    variants = ("baseline", "mpc")
    services = {c: _serve(tmp_path, nodelay_broker.url, config, tmp_path / c, c, c, DAY_STEPS,
                          f"serve_{c}") for c in variants}
    _wait_online(nodelay_broker.url, list(variants))
    houses = {c: _house(tmp_path, nodelay_broker.url, config, c, SPEED_DAY, "--command-wait-s",
                        f"{LOCKSTEP_WAIT_S:g}") for c in variants}
    for c in variants:
        assert f"the log holds {DAY_STEPS} steps (0 missed)" in _finish(
            services[c], tmp_path, f"serve_{c}")
        assert "0 of them under its own rule" in _finish(houses[c], tmp_path, f"house_{c}")
    loaded = load_config(config)
    for c in variants:
        expected = run_scenario(resolve_scenario(loaded, c))
        log = ServiceLog(tmp_path / c)
        got = log.frame()
        cmd = [col.value for col in Col if col.value.startswith("cmd_")]
        pd.testing.assert_frame_equal(got[cmd], expected.timeseries[cmd])
        pd.testing.assert_frame_equal(got.drop(columns=list(TIMING)),
                                      expected.timeseries.drop(columns=list(TIMING)))
        metrics = json.loads((tmp_path / c / "metrics.json").read_text())
        assert metrics.keys() == expected.metrics.keys()
        assert {k: v for k, v in metrics.items() if not k.startswith(TIMING)} == {
            k: v for k, v in expected.metrics.items() if not k.startswith(TIMING)}
        plan = log.last_plan()
        assert plan is not None and plan.plan["step_s"] == 600
        horizon = len(plan.plan["u_fr"])
        assert horizon == (loaded.controller.horizon_steps if c == "mpc" else 0)
        assert {len(plan.plan[k]) for k in ("t_fr_c", "e_bat_wh", "u_s", "gamma")} == {
            horizon}
        kinds = set(log.events()["kind"])
        assert not kinds & {"rejected", "fallback"}, log.events()


def _ran_steps(state: Path) -> int:
    try:
        with sqlite3.connect(f"{(state / FILENAME).as_uri()}?mode=ro", uri=True) as db:
            return db.execute("SELECT COUNT(*) FROM steps WHERE status = 'ran'").fetchone()[0]
    except sqlite3.Error:
        return 0


def _wait_ran(state: Path, steps: int, proc: subprocess.Popen[bytes], folder: Path,
              name: str) -> None:
    """Until the log holds ``steps`` steps that ran."""
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while _ran_steps(state) < steps:
        assert time.monotonic() < deadline and proc.poll() is None, _output(folder, name)
        time.sleep(0.02)


def _retained(url: str, topic: str, timeout_s: float = 5.0) -> bytes:
    """The first message on ``topic`` (its retained one, if any), within ``timeout_s``."""
    got = _first_message(url, topic, timeout_s)
    assert got is not None, f"nothing retained on {topic}"
    return got


def _first_message(url: str, topic: str, timeout_s: float) -> bytes | None:
    """The first message on ``topic`` within ``timeout_s`` (None: none)."""
    got: list[bytes] = []
    with MqttLink(url, client_id="test-retained", availability_topic="test/retained",
                  subscriptions=(topic,), on_message=lambda t, p: got.append(p),
                  session_expiry_s=0) as link:
        link.wait_connected(5.0)
        deadline = time.monotonic() + timeout_s
        while not got and time.monotonic() < deadline:
            time.sleep(0.02)
    return got[0] if got else None


def _stretches(where: list[int], bridge: int = 0) -> list[list[int]]:
    """Runs of step indices, each next one at most ``bridge`` steps after a gap."""
    runs: list[list[int]] = []
    for i in where:
        if runs and i <= runs[-1][-1] + 1 + bridge:
            runs[-1].append(i)
        else:
            runs.append([i])
    return runs


def test_a_service_killed_and_restarted_resumes_its_log_while_the_house_ran_alone(
        tmp_path, nodelay_broker):
    """kill -9 mid-run, then the same command again (with the status page): the log has
    one row per step from the first to the K-th, the steps the service was away are
    missed rows, and the house's truth of them shows it followed its own rule once its
    last command had expired."""
    config, state, steps = _config(tmp_path), tmp_path / "state", 110
    lease = load_config(config).supervisor.command_lease_steps
    step_wall_s = 600 / SPEED_DAY
    first = _serve(tmp_path, nodelay_broker.url, config, state, "k", "mpc", steps, "serve_1")
    _wait_online(nodelay_broker.url, ["k"])
    house = _house(tmp_path, nodelay_broker.url, config, "k", SPEED_DAY)
    _wait_ran(state, 15, first, tmp_path, "serve_1")
    first.send_signal(signal.SIGKILL)
    assert first.wait(10) == -signal.SIGKILL
    second = _serve(tmp_path, nodelay_broker.url, config, state, "k", "mpc", steps, "serve_2",
                    "--http", "0")
    status = _status_json(tmp_path, "serve_2")
    assert status["mode"]["value"] == "outage" and status["grid"]["value"] == "down"
    assert f"the log holds {steps} steps" in _finish(second, tmp_path, "serve_2")
    house.send_signal(signal.SIGTERM)
    assert "(stopped)" in _finish(house, tmp_path, "house_k")

    frame = ServiceLog(state).frame()
    exo = build_exogenous(load_config(config))
    assert list(frame.index) == list(exo.times[:steps])  # one row a step, in order
    assert frame[Col.T_FR_C.value].notna().all(), "the house's truth of every step is in"
    missed = (frame[Col.STEP_ERROR.value] == MISSED_ERROR).to_numpy()
    where = list(missed.nonzero()[0])
    # the time away; a first step after a start, on a busy machine, may take longer than
    # a step and miss the next: counted with the time away
    away = _stretches(where, bridge=2)
    assert len(away) == 1, f"the time away, and no other step missed: {away}"
    assert away[0][0] >= 15 and away[0][-1] < steps - 1, away  # ran before and after
    assert len(away[0]) >= 1.0 / step_wall_s, "a restart takes a second at least"
    own = frame[Col.PLANT_OWN_RULE.value].to_numpy()
    ran = (~missed).nonzero()[0]
    # the last command sent may have gone out before its row was written: one step more
    expired = [i for i in where if i > ran[ran < i].max() + lease]
    assert expired and (own[expired] == 1).all(), own[where]
    with_service = [i for i in ran if i >= 2 and not missed[i - 2:i].any()]
    assert (own[with_service] == 0).all(), "the house followed the service when it was there"
    metrics = json.loads((state / "metrics.json").read_text())
    assert metrics["missed_steps"] == len(where)
    assert metrics["scored_steps"] == metrics["steps"] == steps - len(where)
    assert f"{len(where)} missed" in metrics["note"]


def test_a_house_killed_and_restarted_on_its_state_goes_on_in_step_with_the_service(
        tmp_path, nodelay_broker):
    """``hems house --state DIR`` killed with kill -9 mid-run and started again on it goes
    on at the step after the last one it saved, with its state: the fridge's temperature
    after the restart is the one saved, and the house's truth runs on across the restart.
    The service, whose time the house's clock holds, waits for it meanwhile: its log
    reaches K with one row a step, none missed, and is the in-process simulation's,
    column by column (the step the kill cut short ran again with the command the first
    house had for it)."""
    config, state, kept, steps = _config(tmp_path), tmp_path / "state", tmp_path / "house", 80
    url = nodelay_broker.url
    exo = build_exogenous(load_config(config))
    service = _serve(tmp_path, url, config, state, "r", "mpc", steps, "serve_r")
    _wait_online(url, ["r"])
    house_args = ("--state", str(kept), "--command-wait-s", f"{LOCKSTEP_WAIT_S:g}")
    first = _house(tmp_path, url, config, "r", SPEED_DAY, *house_args)
    _wait_ran(state, 25, service, tmp_path, "serve_r")
    first.send_signal(signal.SIGKILL)
    assert first.wait(10) == -signal.SIGKILL
    saved = json.loads((kept / "house.json").read_text())
    last = exo.times.get_loc(pd.Timestamp(saved["time"]))
    time.sleep(20 * 600 / SPEED_DAY)  # 20 steps' wall time without a house
    assert _ran_steps(state) <= last + 2, "the service waited for the house"
    second = _house(tmp_path, url, config, "r", SPEED_DAY, *house_args)
    assert f"the log holds {steps} steps (0 missed)" in _finish(service, tmp_path, "serve_r")
    second.send_signal(signal.SIGTERM)
    said = _finish(second, tmp_path, "house_r")
    assert f"resumed after the step at {exo.times[last].isoformat()}" in said, said

    frame = ServiceLog(state).frame()
    assert list(frame.index) == list(exo.times[:steps]), "one row a step, in order"
    resumed = frame.iloc[last + 1]
    assert (resumed[Col.T_FR_C.value], resumed[Col.E_BAT_WH.value]) == (
        saved["t_fr_c"], saved["e_bat_wh"]), "the house went on from the state it saved"
    for start, end in ((Col.T_FR_C, Col.T_FR_NEXT_C), (Col.E_BAT_WH, Col.E_BAT_NEXT_WH)):
        assert (frame[start.value].to_numpy()[1:] == frame[end.value].to_numpy()[:-1]).all(), \
            f"{start.value}: each step starts where the one before ended"
    expected = run_scenario(resolve_scenario(load_config(config), "mpc")).timeseries
    pd.testing.assert_frame_equal(frame.drop(columns=list(TIMING)),
                                  expected.iloc[:steps].drop(columns=list(TIMING)))


def _page_address(folder: Path, name: str, proc: subprocess.Popen[bytes]) -> tuple[str, int]:
    """The host and port of the status page the service named."""
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while not (found := re.search(r"status page on http://([\d.]+):(\d+)/",
                                  _output(folder, name))):
        assert time.monotonic() < deadline and proc.poll() is None, _output(folder, name)
        time.sleep(0.05)
    return found.group(1), int(found.group(2))


@pytest.mark.parametrize("asked", [None, "127.0.0.2"], ids=["default", "127.0.0.2"])
def test_the_status_page_listens_on_the_host_asked_for_alone(tmp_path, broker, asked):
    """``--http-host`` (default 127.0.0.1, this machine): the page answers there and on no
    other loopback address. It is up before the house is (no clock yet: waiting)."""
    extra = ("--http", "0") + (() if asked is None else ("--http-host", asked))
    service = _serve(tmp_path, broker.url, _config(tmp_path), tmp_path / "state", "h",
                     "baseline", 5, "serve_h", *extra)
    try:
        host, port = _page_address(tmp_path, "serve_h", service)
        assert host == (asked or "127.0.0.1")
        with urllib.request.urlopen(f"http://{host}:{port}/status.json", timeout=5) as res:
            assert json.load(res)["status"] == "waiting"
        other = "127.0.0.2" if asked is None else "127.0.0.1"
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection((other, port), timeout=5).close()
    finally:
        service.send_signal(signal.SIGTERM)
    assert "stopped by a signal" in _finish(service, tmp_path, "serve_h")


def test_sigterm_ends_the_service_and_the_house_cleanly(tmp_path, nodelay_broker):
    """Each ends after its step, says offline, exits 0; the service writes its metrics."""
    config, state = _config(tmp_path), tmp_path / "state"
    service = _serve(tmp_path, nodelay_broker.url, config, state, "s", "baseline", DAY_STEPS,
                     "serve_s")
    _wait_online(nodelay_broker.url, ["s"])
    house = _house(tmp_path, nodelay_broker.url, config, "s", SPEED_DAY)
    _wait_ran(state, 5, service, tmp_path, "serve_s")
    service.send_signal(signal.SIGTERM)
    assert "stopped by a signal" in _finish(service, tmp_path, "serve_s")
    assert _retained(nodelay_broker.url, Topics("s").service_availability) == b"offline"
    metrics = json.loads((state / "metrics.json").read_text())
    assert metrics["steps"] >= 5 and metrics.keys() >= {"food_safe_usda", "food_safe_cdc"}
    house.send_signal(signal.SIGTERM)
    assert "(stopped)" in _finish(house, tmp_path, "house_s")
    assert _retained(nodelay_broker.url, Topics("s").house_availability) == b"offline"


# ------------------------------------------------------------ the grid (issue 20)

GRID_UP = Path(resilient_hems.__file__).parents[2] / "examples" / "grid_up.toml"
QUARTER_STEPS = 36  # [simulation] days = 0.25
# a 600-s step in 0.3 s: half of SPEED_DAY, so that on a loaded machine an observation is
# not missed (the service waits half a step for it; a step without one is the outage's)
SPEED_GRID = 2000.0


def _grid_up_config(folder: Path, extra: str = "") -> Path:
    """The demo's scenario (examples/grid_up.toml: the grid up until pulled) for a
    quarter of a day, and the TOML ``extra``."""
    path = folder / "grid_up.toml"
    path.write_text(GRID_UP.read_text() + f"\n[simulation]\ndays = 0.25\n{extra}")
    return path


def _wait_mode(folder: Path, name: str, mode: str, proc: subprocess.Popen[bytes]) -> dict:
    """The status page's data once its mode is ``mode`` (the page's tag says it too)."""
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while True:
        data = _status_json(folder, name)
        if data["mode"]["value"] == mode:
            with urllib.request.urlopen(
                    re.search(r"status page on (http://\S+/)", _output(folder, name)).group(1),
                    timeout=5) as res:
                page = res.read().decode()
            assert f'class="tag mode-{mode.replace(" ", "-")}">{mode}<' in page
            return data
        assert time.monotonic() < deadline and proc.poll() is None, (mode, data["mode"])
        time.sleep(0.05)


def test_the_grid_pulled_down_by_a_message_hands_the_house_to_the_mpc(tmp_path,
                                                                       nodelay_broker):
    """The house on the grid: normal mode (source ``normal``, the battery kept full, the
    loads on the grid), the page says so; a malformed ``house/grid/set`` is logged by the
    house and changes nothing; ``{"grid": "down"}`` takes the grid away from the house's
    next step on, and from that step on every step is the MPC's, the page says outage."""
    config, state, url = _grid_up_config(tmp_path), tmp_path / "state", nodelay_broker.url
    service = _serve(tmp_path, url, config, state, "g", "mpc", QUARTER_STEPS, "serve_g",
                     "--http", "0")
    _wait_online(url, ["g"])
    house = _house(tmp_path, url, config, "g", SPEED_GRID, "--command-wait-s",
                   f"{LOCKSTEP_WAIT_S:g}")
    switch = Topics("g").house_grid_set
    with MqttLink(url, client_id="test-switch", availability_topic="test/switch",
                  session_expiry_s=0) as link:
        link.wait_connected(5.0)
        _wait_ran(state, 3, service, tmp_path, "serve_g")
        link.publish(switch, b'{"grid": "sideways"}', qos=1, retain=True)
        assert _wait_mode(tmp_path, "serve_g", "normal", service)["grid"]["value"] == "up"
        _wait_ran(state, 10, service, tmp_path, "serve_g")
        pulled_at = _ran_steps(state)
        link.publish(switch, grid_set_payload(GridSwitch(GridStatus.DOWN)), qos=1, retain=True)
        assert _wait_mode(tmp_path, "serve_g", "outage", service)["grid"]["value"] == "down"
    assert f"the log holds {QUARTER_STEPS} steps (0 missed)" in _finish(
        service, tmp_path, "serve_g")
    said = _finish(house, tmp_path, "house_g")
    assert "rejected on hems/g/house/grid/set: grid: not 'up' or 'down': 'sideways'" in said

    frame = ServiceLog(state).frame()
    source = frame[Col.SOURCE.value].tolist()
    down = source.index("mpc")  # the house's first step without the grid
    assert source[:down] == ["normal"] * down and set(source[down:]) == {"mpc"}, source
    # the log held steps 0 .. pulled_at - 1; the house (lockstep) was then finishing the
    # last of them or in the next, and the switch acts from the step after the one it is
    # heard in (or, heard between two steps, from the next): at most a step more
    assert pulled_at <= down <= pulled_at + 2, (pulled_at, down)
    capacity = load_config(config).battery.capacity_wh
    assert np.allclose(frame[Col.E_BAT_NEXT_WH.value].to_numpy()[:down], capacity), \
        "normal mode keeps the battery full"
    drawn = frame[Col.GRID_IMPORT_WH.value].to_numpy()
    assert drawn[:down].sum() > 0 and (drawn[down:] == 0).all()
    assert ServiceLog(state).last_plan().plan["mode"] == "outage"
    assert json.loads(_retained(url, Topics("g").service_status))["mode"] == "outage"


def test_a_storm_watch_has_the_mpc_plan_with_the_grid_until_the_outage(tmp_path,
                                                                       nodelay_broker):
    """The grid up until 03:00 (the scenario's outage, of which it gives no warning), the
    battery at half: a service with a retained ``storm_watch`` of that outage (heard
    before its first step, as a restarted service hears it) has the MPC plan from its
    first step (source ``mpc`` while the grid is up, the page saying "storm watch") and
    meets the outage with a fuller battery than a service without the watch, which keeps
    normal mode until the grid goes. Each is the in-process simulation of the scenario
    told of the outage by ``[grid] warning_h`` from its start, and not told."""
    outage = "2017-09-11T03:00:00-05:00"
    config = tmp_path / "watch.toml"
    config.write_text(f"[simulation]\ndays = 0.25\n[battery]\ninitial_energy_wh = 2700.0\n"
                      f'[grid]\noutage_start = "{outage}"\n')
    url, watch = nodelay_broker.url, Topics("w").storm_watch
    with MqttLink(url, client_id="test-watch", availability_topic="test/watch",
                  session_expiry_s=0) as link:
        link.wait_connected(5.0)
        link.publish(watch, storm_watch_payload(StormWatch(pd.Timestamp(outage))), qos=1,
                     retain=True)
        services = {h: _serve(tmp_path, url, config, tmp_path / h, h, "mpc", QUARTER_STEPS,
                              f"serve_{h}", *(("--http", "0") if h == "w" else ()))
                    for h in ("w", "n")}
        _wait_online(url, list(services))
        houses = {h: _house(tmp_path, url, config, h, SPEED_GRID, "--command-wait-s",
                            f"{LOCKSTEP_WAIT_S:g}") for h in services}
        _wait_mode(tmp_path, "serve_w", "storm watch", services["w"])
        link.publish(watch, b'{"outage_at": "soon"}', qos=1)  # rejected: the watch stands
    for h in services:
        assert f"the log holds {QUARTER_STEPS} steps (0 missed)" in _finish(
            services[h], tmp_path, f"serve_{h}")
        _finish(houses[h], tmp_path, f"house_{h}")

    loaded = load_config(config)
    at = list(build_exogenous(loaded).times).index(pd.Timestamp(outage))
    frames = {h: ServiceLog(tmp_path / h).frame() for h in services}
    told, untold = (frames[h][Col.SOURCE.value].tolist() for h in ("w", "n"))
    assert told == ["mpc"] * QUARTER_STEPS
    assert untold == ["normal"] * at + ["mpc"] * (QUARTER_STEPS - at)
    assert frames["w"][Col.GRID_IMPORT_WH.value].iloc[:at].sum() > 0, "planned on the grid"
    battery = {h: frames[h][Col.E_BAT_WH.value].iloc[at] for h in services}
    assert battery["w"] > battery["n"], battery
    events = ServiceLog(tmp_path / "w").events()
    assert any(events["kind"].eq("storm_watch")
               & events["text"].str.startswith(f"outage expected at {outage}"))
    assert any(events["kind"].eq("rejected") & events["text"].str.startswith(
        f"{watch}: outage_at: not an ISO 8601 time: 'soon'; the watch known before stands"))
    for h, warning_h in (("w", 3.0), ("n", 0.0)):
        expected = run_scenario(resolve_scenario(
            loaded.updated(grid={"warning_h": warning_h}), "mpc")).timeseries
        pd.testing.assert_frame_equal(frames[h].drop(columns=list(TIMING)),
                                      expected.drop(columns=list(TIMING)))


def test_a_house_restarted_on_its_state_keeps_its_grid_switch(tmp_path, broker):
    """The house's grid pulled down, the house killed with kill -9 and the broker
    restarted (it keeps no retained message: the switch is gone from it): the house
    started again on its ``--state`` still has no grid."""
    config, kept, url = _grid_up_config(tmp_path), tmp_path / "house", broker.url
    topics = Topics("k")
    seen: list[str] = []

    def hear(topic: str, payload: bytes) -> None:
        obs, _ = parse_observation(payload, None, 600, 1e9)
        if obs is not None:
            seen.append(GridStatus(obs.grid).value)

    def watch() -> MqttLink:
        link = MqttLink(url, client_id="test-grid", availability_topic="test/grid",
                        subscriptions=(topics.house_state,), on_message=hear,
                        session_expiry_s=0)
        link.wait_connected(5.0)
        return link

    def wait_seen(n: int, proc: subprocess.Popen[bytes]) -> None:
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while len(seen) < n:
            assert time.monotonic() < deadline and proc.poll() is None, seen
            time.sleep(0.02)

    speed = 1000.0  # 0.6 s a step: the kill comes well before the house's last step
    link = watch()
    first = _house(tmp_path, url, config, "k", speed, "--state", str(kept))
    wait_seen(2, first)
    link.publish(topics.house_grid_set, grid_set_payload(GridSwitch(GridStatus.DOWN)),
                 qos=1, retain=True)
    while "down" not in seen:
        wait_seen(len(seen) + 1, first)
    first.send_signal(signal.SIGKILL)
    assert first.wait(10) == -signal.SIGKILL
    link.close()
    assert json.loads((kept / "house.json").read_text())["grid"] == "down"
    broker.restart()
    assert _first_message(url, topics.house_grid_set, 1.0) is None, "the broker forgot it"
    before = len(seen)
    link = watch()
    second = _house(tmp_path, url, config, "k", speed, "--state", str(kept))
    wait_seen(before + 3, second)
    second.send_signal(signal.SIGTERM)
    link.close()
    _finish(second, tmp_path, "house_k")
    assert seen[:2] == ["up", "up"] and seen[before:] and set(seen[before:]) == {"down"}, seen


runner = CliRunner()


def _one_line_error(args: list[str], needle: str) -> None:
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0], res.output
    assert "Traceback" not in res.output


def test_a_bad_broker_url_or_house_id_is_one_line(tmp_path):
    config = str(_config(tmp_path))
    for command in ("serve", "house"):
        _one_line_error([command, "--config", config, "--broker", "http://x:1"],
                        "is not mqtt or mqtts")
        _one_line_error([command, "--config", config, "--broker", "mqtt://x:1",
                         "--house-id", "a/b"], "house_id")
    _one_line_error(["serve", "--config", config, "--broker", "mqtt://x:1", "--speed", "0"],
                    "--speed 0")
    _one_line_error(["serve", "--config", config, "--broker", "mqtt://x:1",
                     "--stop-after-steps", "145", "--state", str(tmp_path / "s")],
                    "the scenario has 144 steps")


def test_a_state_folder_of_another_scenario_is_refused_in_one_line(tmp_path):
    state = tmp_path / "state"
    with ServiceLog(state) as log:
        keep_scenario(log, resolve_scenario(load_config(_config(tmp_path, 1.0)), "mpc"))
    two_days = str(_config(tmp_path, 2.0))
    _one_line_error(["serve", "--config", two_days, "--broker", "mqtt://127.0.0.1:1",
                     "--state", str(state)], "simulation.days = 1.0 there, 2.0 here")
    _one_line_error(["serve", "--config", str(_config(tmp_path, 1.0)), "--broker",
                     "mqtt://127.0.0.1:1", "--state", str(state), "--controller",
                     "baseline"], "the log of controller mpc, not baseline")
    # the house's state folder too (checked before the broker is looked for)
    one_day = load_config(_config(tmp_path, 1.0))
    exo = build_exogenous(one_day)
    kept = HouseStateFolder(tmp_path / "house", one_day)
    kept.save(House(one_day, exo).snapshot(exo.times[0], {}))
    _one_line_error(["house", "--config", two_days, "--broker", "mqtt://127.0.0.1:1",
                     "--state", str(tmp_path / "house")],
                    "the state of another scenario (simulation.days = 1.0 there, 2.0 here)")


def test_http_without_the_status_page_module_is_one_line(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "resilient_hems.service.status", None)  # not built
    _one_line_error(["serve", "--config", str(_config(tmp_path)), "--broker",
                     "mqtt://127.0.0.1:1", "--state", str(tmp_path / "s"), "--http", "0"],
                    "not built yet")


def test_a_hole_in_the_log_counts_against_the_food_not_for_it():
    """metrics.json of a log with missed steps: the other metrics over the steps that ran,
    the food's verdicts over the whole log with the hole as warm and without power. Before,
    the hole was dropped and a 5-h gap in the middle of the day read as safe."""
    from resilient_hems.config import ScenarioConfig
    from resilient_hems.service.log import MISSED_RECORD
    from resilient_hems.service.serve import log_metrics
    from resilient_hems.sim.record import records_frame

    cfg = ScenarioConfig().updated(simulation={"days": 1.0})
    ran = run_scenario(resolve_scenario(cfg, "mpc"))
    assert ran.metrics["food_safe_usda"] and ran.metrics["food_safe_cdc"]
    whole, note = log_metrics(ran.timeseries, cfg)
    assert note == "" and whole == ran.metrics
    hole = ran.timeseries.index[60:90]  # 10:00-15:00, five hours the service missed
    holed = ran.timeseries.copy()
    holed.loc[hole] = records_frame(list(hole), [MISSED_RECORD] * len(hole)).to_numpy()
    holed = holed.astype(ran.timeseries.dtypes.to_dict())
    got, note = log_metrics(holed, cfg)
    assert "30 missed" in note and (got["missed_steps"], got["scored_steps"]) == (30, 114)
    assert got["food_safe_usda"] is False and got["food_safe_cdc"] is False
    assert got["fridge_violation_samples"] <= ran.metrics["fridge_violation_samples"]
