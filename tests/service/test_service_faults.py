"""The service's faults end to end, over a real mosquitto (tests/service/conftest.py),
nothing mocked at the MQTT level: the broker restarted mid-run; malformed payloads and
unknown topics; stale and missing sensor readings; an exception in the forecaster; a solve
past its deadline.

Where the test must control what the house says, the test is the house (:class:`Driver`,
a peer on the broker like any other): it publishes each step's observation and clock, and
waits for the service's command before the next step (lockstep), so on a loaded machine a
step is slower, never missed.
"""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest

import resilient_hems
import resilient_hems.service.serve as serve_mod
from resilient_hems.config import load_config
from resilient_hems.control.factory import make_controller
from resilient_hems.control.mpc.dp import WarmDP
from resilient_hems.control.mpc.problem import ControllerModel, HorizonInputs, Plan
from resilient_hems.exogenous import build_exogenous
from resilient_hems.messages import Observation
from resilient_hems.service.codec import (
    ONLINE,
    HouseClock,
    Topics,
    clock_payload,
    observation_payload,
    parse_command,
)
from resilient_hems.service.house import run_house
from resilient_hems.service.log import FILENAME, MISSED_ERROR, ServiceLog
from resilient_hems.service.mqtt import MqttLink
from resilient_hems.sim.faults import FORECASTER_FAILURE_MESSAGE, forecaster_failures
from resilient_hems.sim.plant import SimulatedPlant
from resilient_hems.sim.record import Col
from resilient_hems.studies.scenario import resolve_scenario

STEP_S = 600
WAIT_S = 30.0  # generous: a loaded machine
ENV = {**os.environ, "PYTHONPATH": str(Path(resilient_hems.__file__).parents[1])}


def _config(folder: Path, days: float = 1.0, extra: str = "") -> Path:
    """A scenario of ``days`` days, and the TOML ``extra`` (other sections)."""
    path = folder / f"days{days:g}.toml"
    path.write_text(f"[simulation]\ndays = {days}\n{extra}")
    return path


def _serve(folder: Path, url: str, config: Path, state: Path, house_id: str,
           steps: int) -> subprocess.Popen[bytes]:
    out = (folder / "serve.out").open("ab")
    return subprocess.Popen(
        [sys.executable, "-m", "resilient_hems.cli", "serve", "--config", str(config),
         "--broker", url, "--state", str(state), "--house-id", house_id, "--controller",
         "mpc", "--stop-after-steps", str(steps)],
        env=ENV, stdout=out, stderr=subprocess.STDOUT)


def _finish(proc: subprocess.Popen[bytes], folder: Path) -> str:
    try:
        rc = proc.wait(WAIT_S * 2)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(f"the service did not end:\n{(folder / 'serve.out').read_text()[-3000:]}")
    text = (folder / "serve.out").read_text()
    assert rc == 0, f"the service exited {rc}:\n{text[-3000:]}"
    assert "Traceback" not in text, text[-3000:]
    return text


def _wait_online(url: str, house_id: str) -> None:
    """Until the service of ``house_id`` says ``online`` (it has subscribed)."""
    topic = Topics(house_id).service_availability
    seen = threading.Event()
    with MqttLink(url, client_id=f"test-online-{house_id}", availability_topic="test/online",
                  subscriptions=(topic,),
                  on_message=lambda t, p: seen.set() if p == ONLINE else None,
                  session_expiry_s=0) as link:
        link.wait_connected(10.0)
        assert seen.wait(WAIT_S), f"the service of {house_id} is not online"


class Driver:
    """The test as the house: publishes a step's observation (any payload, or none) and
    its clock, then waits for the service's command for the step."""

    def __init__(self, url: str, house_id: str, tz, speed: float = 2000.0) -> None:
        self.topics, self.tz, self.speed = Topics(house_id), tz, speed
        self._heard = threading.Condition()
        self.commands: list[pd.Timestamp] = []
        self.latency_s: dict[pd.Timestamp, float] = {}  # the step's clock to its command
        self.link = MqttLink(url, client_id=f"test-driver-{house_id}",
                             availability_topic=self.topics.house_availability,
                             subscriptions=(self.topics.command,), on_message=self._hear,
                             session_expiry_s=0)
        self.link.wait_connected(10.0)

    def _hear(self, topic: str, payload: bytes) -> None:
        got, _ = parse_command(payload, self.tz)
        if got is not None:
            with self._heard:
                self.commands.append(got[1])
                self._heard.notify_all()

    def publish(self, topic: str, payload: bytes | str, retain: bool = False) -> None:
        self.link.publish(topic, payload, qos=1, retain=retain)

    def step(self, t: pd.Timestamp, state: bytes | None) -> None:
        """The observation first (so it is there when the service's step begins), then
        the clock; then until the command for ``t``."""
        if state is not None:
            self.publish(self.topics.house_state, state)
        sent = time.monotonic()
        self.publish(self.topics.house_clock, clock_payload(HouseClock(t, STEP_S, self.speed)),
                     retain=True)
        deadline = sent + WAIT_S
        with self._heard:
            while t not in self.commands:
                left = deadline - time.monotonic()
                assert left > 0, f"no command for {t}"
                self._heard.wait(left)
        self.latency_s[t] = time.monotonic() - sent

    def close(self) -> None:
        self.link.close()


def _obs(t: pd.Timestamp, t_fr_c: float = 3.0) -> bytes:
    return observation_payload(Observation(time=t, t_fr_c=t_fr_c, e_bat_wh=1200.0))


def _ran_steps(state: Path) -> int:
    try:
        with sqlite3.connect(f"{(state / FILENAME).as_uri()}?mode=ro", uri=True) as db:
            return db.execute("SELECT COUNT(*) FROM steps").fetchone()[0]
    except sqlite3.Error:
        return 0


# ----------------------------------------------------------------- the broker restarted


def test_a_broker_restarted_mid_run_loses_no_step_and_applies_no_command_twice(
        tmp_path, nodelay_broker, monkeypatch):
    """The house (in this process, its plant watched) and the service (a process) over a
    broker stopped for a few steps and started again: both reconnect; the log has one row
    per step, ran or missed; the house ran each step once and gave its plant each command
    once (a QoS 1 redelivery or a command queued over the outage is not applied again)."""
    config, state, steps, speed = _config(tmp_path, 0.5), tmp_path / "state", 48, 2000.0
    cfg = load_config(config)
    ran: list[pd.Timestamp] = []
    sent: list[pd.Timestamp] = []  # each command's expires_at: its time + the lease
    run_step, send = SimulatedPlant.run_step, SimulatedPlant.send

    def watched_run_step(self, now):
        ran.append(now)
        return run_step(self, now)

    def watched_send(self, command, now):
        sent.append(command.expires_at)
        return send(self, command, now)

    monkeypatch.setattr(SimulatedPlant, "run_step", watched_run_step)
    monkeypatch.setattr(SimulatedPlant, "send", watched_send)

    service = _serve(tmp_path, nodelay_broker.url, config, state, "b", steps)
    _wait_online(nodelay_broker.url, "b")
    stop = threading.Event()
    house_error: list[BaseException] = []

    def house() -> None:
        try:
            run_house(cfg, nodelay_broker.url, speed=speed, house_id="b", stop=stop)
        except BaseException as exc:  # reported by the test
            house_error.append(exc)

    thread = threading.Thread(target=house, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + WAIT_S
        while _ran_steps(state) < 10:
            assert time.monotonic() < deadline and service.poll() is None, "no 10 steps"
            time.sleep(0.02)
        nodelay_broker.stop()
        at_stop = len(ran)
        time.sleep(5 * STEP_S / speed)  # a few steps without a broker
        nodelay_broker.start()
        _finish(service, tmp_path)
    finally:
        stop.set()
        thread.join(WAIT_S)
    assert not house_error, house_error

    exo = build_exogenous(cfg)
    frame = ServiceLog(state).frame()
    assert list(frame.index) == list(exo.times[:steps]), "one row a step, in order"
    assert ran == list(exo.times[:len(ran)]), "the house ran each step once, in order"
    assert len(sent) == len(set(sent)) and sent == sorted(sent), \
        "the house gave its plant each command once, in order"
    lease = pd.Timedelta(seconds=cfg.supervisor.command_lease_steps * STEP_S)
    decided = set(frame.index[frame[Col.STEP_ERROR.value] != MISSED_ERROR] + lease)
    assert set(sent) <= decided | {max(sent)}, "only commands the log holds (the last may " \
                                               "have gone before its row)"
    assert any(t > exo.times[at_stop] + lease for t in sent), \
        "the service's commands reached the house after the restart"
    ran_after = frame.index[(frame[Col.STEP_ERROR.value] != MISSED_ERROR).to_numpy()
                            & (frame.index > exo.times[at_stop])]
    assert len(ran_after) > 0, "the service ran steps after the restart"
    events = ServiceLog(state).events()
    kinds = list(events["kind"])
    assert "disconnect" in kinds and "reconnect" in kinds[kinds.index("disconnect"):], events


# ------------------------------------------------------- malformed payloads, unknown topics


def test_malformed_payloads_and_unknown_topics_are_logged_and_the_steps_go_on(
        tmp_path, nodelay_broker):
    config, state, steps, hid = _config(tmp_path), tmp_path / "state", 8, "m"
    times = build_exogenous(load_config(config)).times
    service = _serve(tmp_path, nodelay_broker.url, config, state, hid, steps)
    _wait_online(nodelay_broker.url, hid)
    driver = Driver(nodelay_broker.url, hid, times.tz)
    topics = Topics(hid)
    try:
        for k in range(steps):
            t = times[k]
            if k == 3:
                for junk in (b"{not json", b"[1, 2]", b"", b'{"t_fr_c": 3.0}',
                             b'{"time": "yesterday"}', b"\xff\xfe"):
                    driver.publish(topics.house_state, junk)
                driver.publish(topics.house_clock, b'{"time": "nope"}')
                driver.publish(topics.house_clock, json.dumps(
                    {"time": t.isoformat(), "step_s": 60, "speed": 2000}))
                driver.publish(topics.house_truth, b"not a truth")
                for other in (f"{topics.prefix}/house/unknown", f"{topics.prefix}/whatever",
                              "somewhere/else", topics.service_status):
                    driver.publish(other, b"\x00garbage")
                # a reading out of its range: that reading missing, the rest used
                driver.step(t, _obs(t, t_fr_c=999.0))
            elif k == 5:
                # the last step's observation again (a redelivery): not newer, logged
                driver.publish(topics.house_state, _obs(times[4]))
                driver.step(t, _obs(t))
            else:
                driver.step(t, _obs(t))
        text = _finish(service, tmp_path)
    finally:
        driver.close()
    assert f"the log holds {steps} steps (0 missed)" in text
    log = ServiceLog(state)
    frame = log.frame()
    assert list(frame.index) == list(times[:steps])
    assert (frame[Col.STEP_ERROR.value] == "").all(), frame[Col.STEP_ERROR.value]
    assert frame[Col.MEASURED_T_FR_C.value].isna().tolist() == [k == 3 for k in range(steps)]
    assert frame[Col.MEASURED_E_BAT_WH.value].notna().all()
    rejected = list(log.events().query("kind == 'rejected'")["text"])
    state_rejects = [r for r in rejected if r.startswith(topics.house_state + ":")]
    assert len(state_rejects) >= 7, rejected  # six payloads, and the reading out of range
    assert any("not JSON" in r for r in state_rejects), rejected
    assert any("t_fr_c" in r for r in state_rejects), rejected
    assert any("not newer" in r and times[4].isoformat() in r for r in state_rejects), rejected
    assert sum(r.startswith(topics.house_clock + ":") for r in rejected) == 2, rejected
    assert any(r.startswith(topics.house_truth + ":") for r in rejected), rejected
    assert not any("unknown" in r or "whatever" in r or "somewhere" in r for r in rejected)


# ------------------------------------------------------------------------ stale sensors


def test_stale_and_missing_readings_run_the_step_on_missing_readings(tmp_path,
                                                                     nodelay_broker):
    """Steps 3-4 without an observation (a house that stopped publishing), step 5 with one
    two steps old (stale: none at all), step 6 with one a step old (still read)."""
    config, state, steps, hid = _config(tmp_path), tmp_path / "state", 9, "st"
    times = build_exogenous(load_config(config)).times
    service = _serve(tmp_path, nodelay_broker.url, config, state, hid, steps)
    _wait_online(nodelay_broker.url, hid)
    driver = Driver(nodelay_broker.url, hid, times.tz, speed=1200.0)
    sent = {3: None, 4: None, 5: _obs(times[3]), 6: _obs(times[5])}
    try:
        for k in range(steps):
            driver.step(times[k], sent[k] if k in sent else _obs(times[k]))
        text = _finish(service, tmp_path)
    finally:
        driver.close()
    assert f"the log holds {steps} steps (0 missed)" in text
    log = ServiceLog(state)
    frame = log.frame()
    measured = frame[Col.MEASURED_T_FR_C.value].isna().tolist()
    assert measured == [k in (3, 4, 5) for k in range(steps)], measured
    est = frame[Col.ESTIMATED_STATE.value].tolist()
    assert all(est[k] == 1 for k in (3, 4, 5)), est
    assert frame[Col.EST_T_FR_C.value].notna().all(), "the estimator's model stood in"
    events = log.events()
    fallbacks = list(events.query("kind == 'fallback'")["text"])
    for k in (3, 4):
        assert any(times[k].isoformat() in f for f in fallbacks), fallbacks
    rejected = list(events.query("kind == 'rejected'")["text"])
    assert any("stale" in r and times[3].isoformat() in r for r in rejected), rejected


# --------------------------------------------------------------- the forecaster raising


def test_a_forecaster_that_raises_gives_its_steps_the_safe_default(tmp_path, nodelay_broker):
    """``hems serve`` on a scenario whose forecaster fails (``[faults]
    forecaster_failure_rate``, seeded): exactly the seeded steps' ``step_error`` says why,
    each took the safe default, every other step is the MPC's, each failure is logged, and
    the service runs to its end."""
    config = _config(tmp_path, extra="[faults]\nforecaster_failure_rate = 0.3\nseed = 2\n")
    state, steps, hid = tmp_path / "state", 10, "f"
    cfg = load_config(config)
    times = build_exogenous(cfg).times
    failing = [k for k in range(steps) if times[k] in forecaster_failures(cfg.faults, times)]
    assert 0 < len(failing) < steps - 1, f"the seed fails some steps, not all: {failing}"
    service = _serve(tmp_path, nodelay_broker.url, config, state, hid, steps)
    _wait_online(nodelay_broker.url, hid)
    driver = Driver(nodelay_broker.url, hid, times.tz)
    try:
        for k in range(steps):
            driver.step(times[k], _obs(times[k]))
        text = _finish(service, tmp_path)
    finally:
        driver.close()
    assert f"the log holds {steps} steps (0 missed)" in text
    frame = ServiceLog(state).frame()
    errors = frame[Col.STEP_ERROR.value].tolist()
    sources = frame[Col.SOURCE.value].tolist()
    for k in range(steps):
        if k in failing:
            assert errors[k] == f"forecast: RuntimeError: {FORECASTER_FAILURE_MESSAGE}", errors
            assert sources[k] == "safe_default", sources
            assert f"step {times[k]}: forecast: RuntimeError" in text, text[-3000:]
        else:
            assert errors[k] == "" and sources[k] == "mpc", (errors, sources)


# ------------------------------------------------------------------- a solve past its deadline

DEADLINE_S = 1.0  # [controller] solve_deadline_s: the DP's tens of ms never come near it
STALL_S = 3.0
STALLED = 3  # the step whose solve stalls
PACE_S = 0.4  # each step's least wall length, so that the stalled solve ends mid-run


class StallOnce:
    """The DP's solve, whose ``call``-th call (of one controller) first stalls
    ``stall_s``: a solver that overruns its deadline once."""

    def __init__(self, model: ControllerModel, call: int, stall_s: float) -> None:
        self.dp, self.call, self.stall_s, self.calls = WarmDP(model), call, stall_s, 0

    def __call__(self, inputs: HorizonInputs) -> Plan:
        self.calls += 1
        if self.calls == self.call:
            time.sleep(self.stall_s)
        return self.dp(inputs)


def test_a_solve_past_its_deadline_falls_back_and_the_next_steps_run_on_time(
        tmp_path, nodelay_broker, monkeypatch):
    """The service in this process, its controller's 4th solve stalling 3 s against
    ``[controller] solve_deadline_s = 1``: that step's command is sent at the deadline
    (the previous plan's, its row saying ``time_limit`` after the deadline's wall time),
    the steps while the abandoned solve still runs are answered at once without a second
    solve, the MPC plans again after it, and no step is missed or late."""
    config = _config(tmp_path, extra=f"[controller]\nsolve_deadline_s = {DEADLINE_S}\n")
    state, steps, hid = tmp_path / "state", 14, "d"
    scenario = resolve_scenario(load_config(config), "mpc")
    times = build_exogenous(scenario.config).times
    # each controller gets a solve of its own (the warm-up's makes one call: no stall)
    monkeypatch.setattr(serve_mod, "make_controller", lambda run: make_controller(
        run, solve=lambda model: StallOnce(model, STALLED + 1, STALL_S)))
    stop = threading.Event()
    result: list[object] = []

    def run() -> None:
        try:
            result.append(serve_mod.serve(scenario, nodelay_broker.url, state, house_id=hid,
                                          stop_after_steps=steps, stop=stop))
        except BaseException as exc:  # reported by the test
            result.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    driver = None
    try:
        _wait_online(nodelay_broker.url, hid)
        driver = Driver(nodelay_broker.url, hid, times.tz)
        for k in range(steps):
            assert thread.is_alive(), result
            started = time.monotonic()
            driver.step(times[k], _obs(times[k]))
            time.sleep(max(0.0, started + PACE_S - time.monotonic()))
        thread.join(WAIT_S)
    finally:
        stop.set()
        thread.join(WAIT_S)
        if driver is not None:
            driver.close()
    assert len(result) == 1 and isinstance(result[0], serve_mod.ServeResult), result
    assert (result[0].steps, result[0].missed) == (steps, 0)
    log = ServiceLog(state)
    frame = log.frame()
    assert list(frame.index) == list(times[:steps]), "every step ran, none missed"
    status = frame[Col.SOLVE_STATUS.value].tolist()
    sources = frame[Col.SOURCE.value].tolist()
    took = frame[Col.SOLVE_TIME_S.value].tolist()
    assert status[:STALLED] == ["optimal"] * STALLED and set(sources[:STALLED]) == {"mpc"}
    # the stalled step: the previous plan, sent at the deadline, and why in its row
    assert sources[STALLED] == "previous_plan" and status[STALLED] == "time_limit"
    assert DEADLINE_S <= took[STALLED] < DEADLINE_S + 1.0, took
    late = driver.latency_s[times[STALLED]]
    assert DEADLINE_S <= late < STALL_S, f"the command waited {late:.2f} s"
    # while the abandoned solve runs: at once, on the plans left; then the MPC again
    after = next(k for k in range(STALLED + 1, steps) if status[k] != "time_limit")
    assert after > STALLED + 1, status
    for k in range(STALLED + 1, after):
        assert sources[k] in ("previous_plan", "fallback") and took[k] == 0.0, (sources, took)
        assert driver.latency_s[times[k]] < DEADLINE_S, driver.latency_s
    assert set(sources[after:]) == {"mpc"}, sources
    assert (frame[Col.STEP_ERROR.value] == "").all(), "no step took the safe default"
    assert not set(log.events()["kind"]) & {"fallback", "rejected"}, log.events()
