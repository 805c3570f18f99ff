"""``hems serve``: the controller as a live service over MQTT (SERVICE.md).

The service is ``sim.loop.run_loop`` with live parts: the scenario's forecaster,
estimator and supervised controller, built as ``hems simulate`` builds them; the house
behind MQTT (``service.remote.RemotePlant``); a ``service.clock.LiveClock`` whose time is
the house's clock; and the persistent log (``service.log.ServiceLog``) as the sink, which
after each step also gets the controller's plan and the house's truth of the step when it
arrives. So the service decides what the in-process simulation decides, step for step,
given the same observations in time.

A restart on the same ``--state`` resumes after the log's last step (the steps it was
away are logged missed); the estimator and the controller start fresh, since their state
is not kept. A log is one scenario's: the resolved scenario's TOML is kept in it, and a
service started on it with another scenario is refused.

The grid: the forecaster is wrapped in ``forecast.grid.GridForecaster``, whose timeline
(:class:`StormWatchKeeper`) starts as the scenario's ``[grid]`` and follows the
``storm_watch`` topic (retained, so a restarted service hears it again): a watch says when
the outage is expected, known from when it was heard; one withdrawn gives the scenario's
timeline back. While the house reports the grid up, the grid is expected to stay unless a
watch says otherwise, so the supervisor keeps normal mode; with an outage within the
horizon the MPC plans with the grid until it; with the grid down, the MPC as ever.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from resilient_hems.config import ScenarioConfig, to_toml
from resilient_hems.control.factory import make_controller
from resilient_hems.control.mpc.controller import MPCController
from resilient_hems.control.mpc.problem import Plan
from resilient_hems.control.supervisor import Supervisor, normal_mode
from resilient_hems.estimate import make_estimator
from resilient_hems.exogenous import Exogenous, GridTimeline, build_exogenous, import_limit_wh
from resilient_hems.forecast.factory import make_forecaster
from resilient_hems.forecast.grid import GridForecaster
from resilient_hems.messages import Forecast, GridStatus, Observation
from resilient_hems.metrics import food_metrics, run_metrics
from resilient_hems.service.clock import LiveClock
from resilient_hems.service.codec import (
    ServiceMode,
    StormWatch,
    Topics,
    discovery_messages,
    status_payload,
)
from resilient_hems.service.house import CONNECT_TIMEOUT_S, client_id
from resilient_hems.service.house_state import scenario_difference
from resilient_hems.service.log import MISSED_ERROR, ServiceLog
from resilient_hems.service.mqtt import parse_broker_url
from resilient_hems.service.remote import RemotePlant, Stopped
from resilient_hems.sim.loop import forecaster_of, run_loop
from resilient_hems.sim.record import DTYPES, MAY_BE_NAN, Col, StepRecord
from resilient_hems.studies.scenario import Scenario

log = logging.getLogger(__name__)

CLOCK_WAIT_S = 60.0
"""How long the service waits at start for the house's first clock message [s]."""
TRUTH_WAIT_MAX_S = 10.0
"""At the end, the longest wait for the truth of the last step run [wall s]."""
METRICS_FILE = "metrics.json"
DEFAULT_HTTP_HOST = "127.0.0.1"
"""Where the status page listens by default: this machine only. The page is read-only,
but it shows the house's state and the family's fridge to whoever reaches it."""
EVERY_INTERFACE = ("0.0.0.0", "::", "")
"""The hosts that bind every interface: the service then says the page is the network's."""
SCENARIO_KEY = "scenario_toml"
CONTROLLER_KEY = "controller"
GRID_KEY = "grid"  # the last observation's grid, for the status page (SERVICE.md)


class ServiceError(Exception):
    """A mistake of the user's (an option, a state folder of another scenario): one line."""


@dataclass(frozen=True)
class ServeResult:
    """What a run of the service left: the log's steps (ran and missed), its metrics file
    and, when the metrics cover only part of the log, why (else "")."""

    steps: int
    missed: int
    metrics_path: Path
    note: str
    stopped_by: str = ""  # "": it reached its last step


# ------------------------------------------------------------------------ the grid


_NO_ARRAY = np.empty(0)


def service_mode(obs: Observation | None, grid: GridForecaster, now: pd.Timestamp
                 ) -> ServiceMode:
    """The service's mode at the step at ``now``: outage unless the house reports the grid
    up (no observation: not reported); else the supervisor's own test
    (``control.supervisor.normal_mode``) on the grid this step's forecast expects."""
    if obs is None or obs.grid is not GridStatus.UP:
        return ServiceMode.OUTAGE
    expected = Forecast(pv_wh=_NO_ARRAY, t_house_c=_NO_ARRAY, secondary_wh=_NO_ARRAY,
                        grid_wh=grid.expected_wh(now))
    return ServiceMode.NORMAL if normal_mode(obs, expected) else ServiceMode.STORM_WATCH


class StormWatchKeeper:
    """The grid the service's forecaster expects (``grid.timeline``), from the scenario's
    ``[grid]`` and the storm watches heard (:meth:`hear`, paho's thread).

    The scenario's timeline is the starting point, with the grid's import limit whatever
    it says (a house reported up, a scenario down from its start switched up say, expects
    its grid to stay). A watch makes it ``GridTimeline(outage_at, limit, watch_from=the
    service's time when heard)``; before the house's first clock (a retained watch heard
    at start) the scenario's start, since every step the service runs comes after. A watch
    withdrawn gives the scenario's timeline back. Each is an event in the log. The
    timeline is replaced whole, one reference, so the step loop reads one or the other."""

    def __init__(self, grid: GridForecaster, start: pd.Timestamp,
                 now: Callable[[], pd.Timestamp | None],
                 event: Callable[[str, str], None]) -> None:
        self.grid, self.start, self.now, self.event = grid, start, now, event
        self.base = grid.timeline  # the scenario's (:func:`grid_forecaster`)

    def hear(self, watch: StormWatch) -> None:
        if watch.outage_at is None:
            base = self.base
            self.grid.timeline = base
            told = ("the grid expected to stay while up"
                    if base.watch_from is None or base.outage_at is None
                    else f"its own watch, from {base.watch_from.isoformat()}, of an outage at "
                         f"{base.outage_at.isoformat()}")
            self.event("storm_watch", f"none: the scenario's grid timeline ({told})")
            return
        now = self.now()
        heard = self.start if now is None else now
        self.grid.timeline = GridTimeline(watch.outage_at, self.base.import_limit_wh,
                                          watch_from=heard)
        self.event("storm_watch", f"outage expected at {watch.outage_at.isoformat()}, heard "
                                  f"at {heard.floor('s').isoformat()}")


def grid_forecaster(scenario: Scenario, exo: Exogenous) -> GridForecaster:
    """The scenario's forecaster (``sim.loop.forecaster_of``, its faults included) with
    the grid expected added outermost, as a simulation adds it
    (``sim.loop.run_closed_loop``), on the scenario's timeline with the grid's import
    limit (:class:`StormWatchKeeper`); so a run with the grid down throughout is the
    simulation's, as is one on the scenario's own ``[grid]``."""
    cfg = scenario.config
    timeline = replace(GridTimeline.of(cfg), import_limit_wh=import_limit_wh(cfg))
    return GridForecaster(forecaster_of(cfg, exo), timeline, cfg.controller.horizon_steps,
                          cfg.simulation.step_s)


# ------------------------------------------------------------------ the log as sink


def plan_payload(plan: Plan | None, made_at: pd.Timestamp, step_s: int, mode: str,
                 source: str, charge_limit_wh: float) -> dict[str, Any]:
    """SERVICE.md's plan: the states at each step's end, the circuits' plan and the
    battery's planned charge [Wh] (the MPC's Gamma is in units of the normal charge
    limit); empty lists without a plan."""
    def floats(x: np.ndarray) -> list[float]:
        return [float(v) for v in x]

    def flags(x: np.ndarray) -> list[int]:
        return [int(v > 0.5) for v in x]

    return {"time": made_at.isoformat(), "step_s": step_s, "mode": mode, "source": source,
            "t_fr_c": [] if plan is None else floats(plan.t_fr_c),
            "e_bat_wh": [] if plan is None else floats(plan.e_bat_wh),
            "u_fr": [] if plan is None else flags(plan.u_fr),
            "u_s": [] if plan is None else flags(plan.u_s),
            "gamma": [] if plan is None else floats(plan.gamma * charge_limit_wh)}


_SOURCE_AT = list(Col).index(Col.SOURCE)
Truth = Mapping[str, float | int]
"""A step's simulation-only values from the house, by column name."""


class LogWriter:
    """The log's writes that no step waits for (the house's truths and the events, which
    come in paho's thread; the plan and the grid after a step), made in a thread of their
    own: each write is a synced transaction, and neither paho's thread, which delivers
    the next step's clock and observation, nor the step loop should wait for the disk. A
    burst of truths (a restarted service is handed those of every step it was away for)
    is one transaction; of the plans asked for meanwhile only the newest is written."""

    def __init__(self, service_log: ServiceLog,
                 on_truths: Callable[[list[tuple[pd.Timestamp, Truth]]], None]) -> None:
        self.log, self.on_truths = service_log, on_truths
        self._jobs: queue.Queue[tuple[str, tuple[Any, ...]] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._work, name="log-writer", daemon=True)
        self._thread.start()

    def truth(self, time: pd.Timestamp, values: Truth) -> None:
        self._jobs.put(("truth", (time, values)))

    def event(self, time: pd.Timestamp, kind: str, text: str) -> None:
        self._jobs.put(("event", (time, kind, text)))

    def plan(self, time: pd.Timestamp, plan: dict[str, Any]) -> None:
        self._jobs.put(("plan", (time, plan)))

    def state(self, key: str, value: Any) -> None:
        self._jobs.put(("state", (key, value)))

    def close(self, timeout_s: float = 10.0) -> None:
        """Make the writes asked for so far, then end (``timeout_s`` at most)."""
        self._jobs.put(None)
        self._thread.join(timeout_s)

    def _work(self) -> None:
        done = False
        while not done:
            jobs = [self._jobs.get()]
            while not self._jobs.empty():
                jobs.append(self._jobs.get_nowait())
            done = None in jobs
            asked = [job for job in jobs if job is not None]
            plans = [args for kind, args in asked if kind == "plan"]
            try:
                for kind, args in asked:
                    if kind == "event":
                        self.log.event(*args)
                    elif kind == "state":
                        self.log.state_set(*args)
                if plans:
                    self.log.save_plan(*plans[-1])
                if truths := [args for kind, args in asked if kind == "truth"]:
                    self.on_truths(truths)
            except Exception:  # a write that fails must not end the writes after it
                log.exception("a write to the service log failed")


class LogSink:
    """``run_loop``'s sink: each step's row into the log, committed before the next step
    (its command is sent: a kill -9 after loses nothing decided), then its plan, the grid
    and the service's status, written by :attr:`writer`; the house's truth of a step goes
    into the step's simulation-only columns whenever it comes (:meth:`truths`), held until
    the step's row is there if it comes first. ``close`` leaves the log open: the last
    step's truth may still be on its way. ``grid``: the forecaster whose expected grid
    gives the step's mode (:func:`service_mode`)."""

    def __init__(self, service_log: ServiceLog, plant: RemotePlant, controller: Supervisor,
                 step_s: int, publish_status: Callable[[str, pd.Timestamp], None],
                 grid: GridForecaster) -> None:
        self.log, self.plant, self.controller = service_log, plant, controller
        self.step_s, self.publish_status, self.grid = step_s, publish_status, grid
        self._lock = threading.Condition()
        self._pending: dict[pd.Timestamp, Truth] = {}
        self._completed: pd.Timestamp | None = None  # the newest step completed
        self._plan: tuple[Plan | None, pd.Timestamp | None] = (None, None)
        self._grid: str | None = service_log.state_get(GRID_KEY)
        self.last_ran: pd.Timestamp | None = None
        self.writer = LogWriter(service_log, self.truths)

    def append(self, time: pd.Timestamp, record: StepRecord) -> None:
        with self._lock:
            self.log.append(time, record)
            self._flush([time])
        self.last_ran = time
        obs = self.plant.last
        grid = GridStatus.DOWN if obs is None else GridStatus(obs.grid)
        if grid.value != self._grid:  # written when it changes: each write is a sync
            self.writer.state(GRID_KEY, grid.value)
            self._grid = grid.value
        mode = service_mode(obs, self.grid, time).value
        inner = self.controller.inner
        plan = inner.last_plan if isinstance(inner, MPCController) else None
        if plan is not self._plan[0]:  # a fresh plan: made at this step
            self._plan = (plan, time)
        made_at = self._plan[1] or time
        self.writer.plan(made_at, plan_payload(
            plan, made_at, self.step_s, mode, str(record[_SOURCE_AT]),
            self.controller.model.battery.charge_limit_wh))
        self.publish_status(mode, time)

    def missed(self, times: list[pd.Timestamp]) -> None:
        """LiveClock's ``on_missed``: the steps logged missed, with any truth come for them."""
        with self._lock:
            self.log.append_missed(times)
            self._flush(times)

    def _flush(self, times: list[pd.Timestamp]) -> None:
        """The truths held for ``times``, just logged, into their rows."""
        held = [(t, self._pending.pop(t)) for t in times if t in self._pending]
        if held:
            self.log.complete_many(held)
            self._done([t for t, _ in held])
        for t in [t for t in self._pending if t < times[-1]]:  # steps the log never holds
            del self._pending[t]

    def _done(self, times: list[pd.Timestamp]) -> None:
        newest = max(times)
        if self._completed is None or newest > self._completed:
            self._completed = newest
        self._lock.notify_all()

    def truths(self, truths: list[tuple[pd.Timestamp, Truth]]) -> None:
        """The house's truths of steps (their starts and values), into their rows; one that
        comes before its row is held for it; one of a step the log will never hold is an
        event."""
        with self._lock:
            found = self.log.complete_many(truths)
            last = self.log.last_time()
            done = [t for (t, _), ok in zip(truths, found, strict=True) if ok]
            if done:
                self._done(done)
            stray = []
            for (t, values), ok in zip(truths, found, strict=True):
                if ok:
                    continue
                if last is None or t > last:
                    self._pending[t] = values
                else:
                    stray.append(t)
        for t in stray:
            self.log.event(t, "rejected", f"house/truth for {t.isoformat()}: a step not "
                                          "in the log")

    def wait_complete(self, step: pd.Timestamp, timeout_s: float) -> bool:
        """Wait ``timeout_s`` at most until the truth of the step at ``step`` is in."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while self._completed is None or self._completed < step:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._lock.wait(left)
        return True

    def close(self) -> None:
        """Nothing: the service closes the log once the last truth is in."""


# ------------------------------------------------------------------ the scenario's log


def keep_scenario(service_log: ServiceLog, scenario: Scenario) -> None:
    """Keep the resolved scenario's TOML and controller in a new log; refuse a log that
    holds another's (a ServiceError naming the first difference)."""
    cfg, name = scenario.config, scenario.name
    stored = service_log.state_get(SCENARIO_KEY)
    if stored is None:
        service_log.state_set(SCENARIO_KEY, to_toml(cfg))
        service_log.state_set(CONTROLLER_KEY, name)
        return
    where = service_log.path
    logged = service_log.state_get(CONTROLLER_KEY)
    if logged != name:
        raise ServiceError(f"{where} is the log of controller {logged}, not {name}: use "
                           "another --state (or the same --controller)")
    differs = scenario_difference(stored, cfg, str(where))
    if differs is not None:
        raise ServiceError(f"{where} is the log of another scenario ({differs}): use another "
                           "--state")


def logged_steps(service_log: ServiceLog, cfg: ScenarioConfig) -> int:
    """The steps the log holds, ran or missed: every step from the scenario's start to its
    last (a log has no gap)."""
    last = service_log.last_time()
    if last is None:
        return 0
    step = pd.Timedelta(seconds=cfg.simulation.step_s)
    return (last - pd.Timestamp(cfg.simulation.start)) // step + 1


# ------------------------------------------------------------------------- metrics


_CHECKED = [c.value for c in Col if DTYPES[c] != "string" and c not in MAY_BE_NAN]


def log_metrics(frame: pd.DataFrame, cfg: ScenarioConfig) -> tuple[dict[str, Any], str]:
    """``hems simulate``'s metrics of the log's frame, and ""; when the frame has steps
    without a complete record (missed, or their truth never came), the metrics of those
    that have one and a note saying so (``run_metrics`` scores no step that did not run
    with its outcome known), with the counts, and the food-safety verdicts of the whole
    log, holes counted against the food. An empty log (a service stopped before its first
    step) has no metrics, only the note and the counts."""
    fr, sim = cfg.fridge, cfg.simulation
    if not len(frame):
        note = "no metrics: the log holds no step"
        return {"note": note, "log_steps": 0, "missed_steps": 0, "scored_steps": 0}, note

    def metrics(ts: pd.DataFrame) -> dict[str, Any]:
        return run_metrics(ts, sim.step_s, fr.t_low_c, fr.t_high_c,
                           food=cfg.food_safety.rules(), always_on_w=cfg.loads.always_on_w)

    complete = np.isfinite(frame[_CHECKED].to_numpy(dtype=float)).all(axis=1)
    if complete.all():
        return metrics(frame), ""
    missed = int((frame[Col.STEP_ERROR.value] == MISSED_ERROR).sum())
    scored = int(complete.sum())
    note = (f"metrics over the {scored} of {len(frame)} logged steps whose record is "
            f"complete: {missed} missed, {len(frame) - scored - missed} ran without the "
            "house's truth")
    out = metrics(frame[complete]) if scored else {}
    # the food's verdicts over the whole log: a spell must not be cut short by a hole in
    # it, and a hole counts as warm and without power (metrics.food_metrics)
    food = food_metrics(frame, sim.step_s, fr.t_high_c, cfg.food_safety.rules())
    return {**out, **food, "note": note, "log_steps": len(frame), "missed_steps": missed,
            "scored_steps": scored}, note


def write_metrics(frame: pd.DataFrame, cfg: ScenarioConfig, path: Path) -> str:
    """``DIR/metrics.json`` of the log's ``frame`` (:func:`log_metrics`), written whole or
    not at all; the note."""
    metrics, note = log_metrics(frame, cfg)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(metrics, indent=1, default=str) + "\n")
    tmp.replace(path)
    return note


# ------------------------------------------------------------------------- the service


def status_server(state_dir: Path, host: str, port: int) -> Any:
    """The status page (``service.status``, another slice) on ``host:port``: a
    ServiceError while that module is not there, or when the address cannot be bound (a
    port in use, a host that is none of this machine's)."""
    try:
        from resilient_hems.service.status import start_status_server
    except ModuleNotFoundError as exc:
        if exc.name != "resilient_hems.service.status":
            raise
        raise ServiceError("--http: the status page (resilient_hems.service.status) is not "
                           "built yet") from None
    try:
        return start_status_server(state_dir, host=host, port=port)
    except OSError as exc:
        raise ServiceError(f"--http-host {host} --http {port}: the status page cannot listen "
                           f"there: {exc.strerror or exc}") from None


def warm_up(scenario: Scenario, exo: Exogenous) -> None:
    """One step's forecast, estimate and decision on parts of its own, thrown away: a
    process's first solve loads the DP's kernels and fills caches (tens of ms, which at a
    high speed is a step's command sent late); the service's own parts stay untouched.
    A part that raises here only costs the warm-up (logged): the step loop gives a failing
    part's step the safe default, and the service must not die before it. The forecaster
    is the scenario's without its faults: a failure injected at the first step would skip
    the solve the warm-up is for."""
    cfg = scenario.config
    now = exo.times[0]
    obs = Observation(time=now, t_fr_c=cfg.fridge.initial_temp_c,
                      e_bat_wh=cfg.battery.initial_energy_wh)
    try:
        forecast = make_forecaster(cfg, exo).forecast(now, obs)
        estimate = make_estimator(cfg).estimate(obs, forecast)
        make_controller(scenario.run).decide(obs, forecast, estimate)
    except Exception as exc:  # the loop handles the part's failure at its step
        log.warning("warm-up step failed (%s: %s); going on", type(exc).__name__, exc)


def serve(scenario: Scenario, url: str, state_dir: Path, *, speed: float | None = None,
          house_id: str = "house", stop_after_steps: int | None = None,
          http_port: int | None = None, http_host: str = DEFAULT_HTTP_HOST,
          stop: threading.Event | None = None,
          notes: Callable[[str], None] = log.info) -> ServeResult:
    """Run the service for the resolved ``scenario`` against the house ``house_id`` on the
    broker at ``url`` until its log holds ``stop_after_steps`` steps (default: the
    scenario's) or ``stop`` is set; then write ``state_dir/metrics.json``.

    ``speed``: the house's, if given (checked against its clock); ``http_port``: the
    status page's, on ``http_host`` (this machine only by default; SERVICE.md). A
    ServiceError, ValueError (a bad URL or house id), TimeoutError (no broker, no house
    clock), ``mqtt.MqttError`` or ``log.ServiceLogError`` for what the user can fix; each
    message is one line."""
    cfg = scenario.config
    n_steps = cfg.simulation.n_steps
    topics = Topics(house_id)
    parse_broker_url(url)
    if speed is not None and not speed > 0:
        raise ServiceError(f"--speed must be > 0, not {speed}")
    stop_after = n_steps if stop_after_steps is None else stop_after_steps
    if not 0 <= stop_after <= n_steps:
        raise ServiceError(f"--stop-after-steps {stop_after}: the scenario has {n_steps} "
                           "steps (simulation.days)")
    stop = threading.Event() if stop is None else stop
    state_dir = Path(state_dir)
    service_log = ServiceLog(state_dir)
    try:
        keep_scenario(service_log, scenario)
        stopped_by = ""
        if logged_steps(service_log, cfg) < stop_after:
            stopped_by = _run(scenario, url, service_log, topics, speed, stop_after,
                              http_port, http_host, stop, notes)
        frame = service_log.frame()
        note = write_metrics(frame, cfg, state_dir / METRICS_FILE)
    finally:
        service_log.close()
    missed = int((frame[Col.STEP_ERROR.value] == MISSED_ERROR).sum())
    return ServeResult(len(frame), missed, state_dir / METRICS_FILE, note, stopped_by)


def _run(scenario: Scenario, url: str, service_log: ServiceLog, topics: Topics,
         speed: float | None, stop_after: int, http_port: int | None, http_host: str,
         stop: threading.Event, notes: Callable[[str], None]) -> str:
    """:func:`serve`'s run, on its open log: how it ended ("": at its last step)."""
    cfg = scenario.config
    step_s = cfg.simulation.step_s
    server = status_server(service_log.path.parent, http_host, http_port) \
        if http_port is not None else None
    if server is not None:
        notes(f"status page on {server.url}" + (
            " (every interface: anyone on the network can read it)"
            if http_host in EVERY_INTERFACE else ""))
    exo = build_exogenous(cfg)
    warm_up(scenario, exo)
    controller = make_controller(scenario.run)

    def event(kind: str, text: str) -> None:
        when = plant.time.now() if plant.time.clock is not None else pd.Timestamp.now(
            tz="UTC")
        sink.writer.event(when, kind, text)

    def publish_status(mode: str, last: pd.Timestamp | None) -> None:
        link.publish(topics.service_status, status_payload(mode, last), qos=0, retain=True)

    plant = RemotePlant(topics, step_s, cfg.battery.capacity_wh, exo.times.tz,
                        observe_wait_s=0.0, events=event, stop=stop)
    forecaster = grid_forecaster(scenario, exo)
    sink = LogSink(service_log, plant, controller, step_s, publish_status, forecaster)
    plant.on_truth = sink.writer.truth
    plant.on_storm_watch = StormWatchKeeper(
        forecaster, exo.times[0],
        lambda: plant.time.now() if plant.time.clock is not None else None, event).hear
    link = plant.connect(url, client_id(topics, "service"))
    try:
        link.wait_connected(CONNECT_TIMEOUT_S)
        for topic, payload in discovery_messages(topics, f"resilient-hems {topics.house_id}"):
            link.publish(topic, payload, qos=1, retain=True)
        publish_status(ServiceMode.STARTING.value, service_log.last_time())
        house = plant.time.wait_first(CLOCK_WAIT_S, stop)
        if speed is not None and not math.isclose(speed, house.speed):
            raise ServiceError(f"--speed {speed:g}, but the house runs at {house.speed:g} "
                               "(its house/clock): give the house's, or none")
        step_wall_s = step_s / house.speed
        plant.observe_wait_s = step_wall_s / 2  # as long as the house waits for a command

        clock = LiveClock(start=exo.times[0], step_s=step_s, now=plant.time.now,
                          sleep=lambda wall_s: plant.time.pause(wall_s, stop),
                          stop_after=stop_after,
                          resume_after=service_log.last_time(), speed=house.speed,
                          on_missed=sink.missed)
        ended = ""
        try:
            run_loop(plant, forecaster, make_estimator(cfg), controller,
                     clock, sink, limits=cfg.supervisor)
        except Stopped:
            ended = "signal"
        if plant.truth_seen and sink.last_ran is not None:
            sink.wait_complete(sink.last_ran, min(step_wall_s, TRUTH_WAIT_MAX_S))
        return ended
    except Stopped:  # before the first step
        return "signal"
    finally:
        link.close()
        sink.writer.close()
        if server is not None:
            server.close()
