"""The service and the simulated house as two processes over a real mosquitto
(tests/service/conftest.py): one simulated day gives the commands and metrics of the
in-process simulation; a service killed with kill -9 and restarted resumes from its log
(one row per step, the steps it was away missed) while the house followed its own rule;
and the user's mistakes are one line, exit code 2."""

from __future__ import annotations

import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

import resilient_hems
from resilient_hems.cli import app
from resilient_hems.config import load_config
from resilient_hems.exogenous import build_exogenous
from resilient_hems.service.codec import ONLINE, Topics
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
    got: list[bytes] = []
    with MqttLink(url, client_id="test-retained", availability_topic="test/retained",
                  subscriptions=(topic,), on_message=lambda t, p: got.append(p),
                  session_expiry_s=0) as link:
        link.wait_connected(5.0)
        deadline = time.monotonic() + timeout_s
        while not got and time.monotonic() < deadline:
            time.sleep(0.02)
    assert got, f"nothing retained on {topic}"
    return got[0]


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
