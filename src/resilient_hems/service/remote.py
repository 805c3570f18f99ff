"""The house as the service sees it over MQTT: :class:`RemotePlant`, the loop's ``Plant``
(``sim.loop``), and :class:`HouseTime`, the house's clock as the service's time source.

Everything the house says arrives in paho's thread (:meth:`RemotePlant.hear`) and is only
kept there: the newest observation, the clock, the house's availability; a simulated
house's truth of a step is handed on (``on_truth``) for the log, and a storm watch
(``storm_watch``, anyone's) to ``on_storm_watch``. The loop's thread takes
what it needs when it needs it, so a house that is late, silent or sends garbage costs the
step its readings (the estimator and the supervisor act on missing ones), never the loop.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

import pandas as pd

from resilient_hems.messages import Ack, Command, Observation
from resilient_hems.service.codec import (
    ONLINE,
    HouseClock,
    StormWatch,
    Topics,
    command_payload,
    parse_clock,
    parse_observation,
    parse_storm_watch,
    parse_truth,
)
from resilient_hems.service.mqtt import MqttLink

EventSink = Callable[[str, str], None]
"""Where a rejected payload or a change of the house is told: (kind, text)."""
TruthSink = Callable[[pd.Timestamp, dict[str, float | int]], None]
"""Where a simulated house's truth of a step goes: (the step's start, its values)."""
WatchSink = Callable[[StormWatch], None]
"""Where a storm watch heard goes (one that is withdrawn too: ``outage_at`` None)."""


STOP_CHECK_S = 0.25
"""A wait checks for a stop at least this often [wall s]."""


class Stopped(BaseException):
    """The service was asked to stop (SIGINT, SIGTERM): raised in the loop's thread from a
    wait, a BaseException so that no step's ``except Exception`` takes it for a failure."""


HELD_S = 1e-6
"""The house's time stops this short of the start of a step the house has not begun [s]."""


class HouseTime:
    """The house's simulated time (``house/clock``): the time it last published plus the
    wall time since it was received, times its speed (by the monotonic clock), but not
    into the next step: that step begins when the house's clock says so. So the service
    steps with the house: a house that is late (or stops) holds the time, a step it has
    not begun is neither started early (before its observation) nor counted as over; and
    a step is over once the house has published the clock of a later one."""

    def __init__(self, wall_s: Callable[[], float] = time.monotonic) -> None:
        self._wall_s = wall_s
        self._state = threading.Condition()
        self._anchor: tuple[HouseClock, float] | None = None

    def update(self, clock: HouseClock) -> None:
        with self._state:
            self._anchor = (clock, self._wall_s())
            self._state.notify_all()

    @property
    def clock(self) -> HouseClock | None:
        """The last clock message received (None: none yet)."""
        with self._state:
            return None if self._anchor is None else self._anchor[0]

    def wait_first(self, timeout_s: float, stop: threading.Event | None = None
                   ) -> HouseClock:
        """The first clock message, waited for ``timeout_s`` at most: TimeoutError after."""
        deadline = time.monotonic() + timeout_s
        with self._state:
            while self._anchor is None:
                if stop is not None and stop.is_set():
                    raise Stopped
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no house clock (house/clock) within {timeout_s:g} s: "
                                       "is `hems house` running on this broker and house id?")
                self._state.wait(min(left, STOP_CHECK_S))
            return self._anchor[0]

    def now(self) -> pd.Timestamp:
        with self._state:
            if self._anchor is None:
                raise RuntimeError("no house clock yet (HouseTime.wait_first first)")
            clock, at_s = self._anchor
        ran_s = min((self._wall_s() - at_s) * clock.speed, clock.step_s - HELD_S)
        return clock.time + pd.Timedelta(seconds=ran_s)

    def pause(self, wall_s: float, stop: threading.Event) -> None:
        """``service.clock.LiveClock``'s sleep: ``wall_s``, or until the house's next clock
        while the time is held at the end of its step (:data:`STOP_CHECK_S` at most, so
        that a stop is seen); Stopped once ``stop`` is set."""
        with self._state:
            if self._anchor is not None:
                clock, at_s = self._anchor
                if (self._wall_s() - at_s) * clock.speed >= clock.step_s - HELD_S:
                    wall_s = STOP_CHECK_S
            self._state.wait(min(wall_s, STOP_CHECK_S))
        if stop.is_set():
            raise Stopped


def missing_observation(now: pd.Timestamp) -> Observation:
    """A step's observation when the house said nothing usable for it: every reading
    missing, nothing known served, the grid not said (down)."""
    nan = math.nan
    return Observation(time=now, t_fr_c=nan, e_bat_wh=nan, t_fr_age_s=nan,
                       e_bat_age_s=nan)


class RemotePlant:
    """A house behind MQTT, for ``sim.loop.run_loop``.

    ``observe(now)`` waits at most ``observe_wait_s`` (wall) for an observation of ``now``
    or later and gives the newest held, each observation to one step only (its ``served``
    is counted once); one a step old is used if nothing newer comes. Without one, every
    reading is missing. ``apply`` publishes the command (QoS 1) and returns its receipt:
    what the house did arrives in its next observation (and a simulated house's truth, to
    ``on_truth``, if set; a storm watch, to ``on_storm_watch``, if set). ``step_s``,
    ``e_bat_max_wh`` and ``tz`` are the scenario's, for the codec; ``events(kind, text)``
    hears rejections and the house's comings and goings;
    once ``stop`` is set, ``observe`` raises :class:`Stopped`."""

    def __init__(self, topics: Topics, step_s: int, e_bat_max_wh: float, tz: Any,
                 observe_wait_s: float, events: EventSink, on_truth: TruthSink | None = None,
                 stop: threading.Event | None = None) -> None:
        self.topics, self.step_s, self.e_bat_max_wh, self.tz = topics, step_s, e_bat_max_wh, tz
        self.observe_wait_s = observe_wait_s
        self.events, self.on_truth = events, on_truth
        self.on_storm_watch: WatchSink | None = None
        self.stop = threading.Event() if stop is None else stop
        self.time = HouseTime()
        self.link: MqttLink | None = None
        self.truth_seen = False  # a simulated house (it sends house/truth)
        self.last: Observation | None = None  # the observation the last step got
        self._held = threading.Condition()
        self._newest: bytes | None = None  # the newest house/state payload, parsed when used
        self._newest_time: pd.Timestamp | None = None
        self._used: pd.Timestamp | None = None  # the time of the last observation used

    @property
    def subscriptions(self) -> tuple[str, ...]:
        t = self.topics
        return (t.house_state, t.house_clock, t.house_availability, t.house_truth,
                t.storm_watch)

    def connect(self, url: str, client_id: str, **link_options: Any) -> MqttLink:
        """The service's link to the broker, with this plant hearing the house's topics;
        ``link_options`` go to :class:`MqttLink` (credentials, CA file)."""
        self.link = MqttLink(url, client_id=client_id,
                             availability_topic=self.topics.service_availability,
                             subscriptions=self.subscriptions, on_message=self.hear,
                             on_connection=self._connection,
                             latest_only=(self.topics.house_clock,), **link_options)
        return self.link

    # ----------------------------------------------------------- paho's thread

    def hear(self, topic: str, payload: bytes) -> None:
        """A message from the house: kept, or handed on, or rejected (told to ``events``)."""
        t = self.topics
        if topic == t.house_state:
            self._keep_state(payload)
        elif topic == t.house_clock:
            clock, reasons = parse_clock(payload, self.tz)
            if clock is None:
                self.events("rejected", f"{topic}: {'; '.join(reasons)}")
            elif clock.step_s != self.step_s:
                self.events("rejected", f"{topic}: step_s {clock.step_s} is not the "
                                        f"scenario's {self.step_s}")
            else:
                self.time.update(clock)
        elif topic == t.house_truth:
            got, reasons = parse_truth(payload, self.tz)
            if got is None:
                self.events("rejected", f"{topic}: {'; '.join(reasons)}")
            else:
                self.truth_seen = True
                if self.on_truth is not None:
                    self.on_truth(*got)
        elif topic == t.storm_watch:
            watch, reasons = parse_storm_watch(payload, self.tz)
            if watch is None:
                self.events("rejected", f"{topic}: {'; '.join(reasons)}; the watch known "
                                        "before stands")
            elif self.on_storm_watch is not None:
                self.on_storm_watch(watch)
        elif topic == t.house_availability:
            self.events("house", "online" if payload == ONLINE else
                        f"{payload.decode('utf-8', 'replace')[:40] or 'availability deleted'}")

    def _keep_state(self, payload: bytes) -> None:
        # only the time is read here; the whole payload is parsed (its rejections logged)
        # once, for the step that uses it
        obs, reasons = parse_observation(payload, None, self.step_s, self.e_bat_max_wh,
                                         self.tz)
        if obs is None:
            self.events("rejected", f"{self.topics.house_state}: {'; '.join(reasons)}")
            return
        with self._held:
            held = self._newest_time
            if held is None or obs.time > held:
                self._newest, self._newest_time = payload, obs.time
                self._held.notify_all()
                return
        # a redelivery, or a reading that arrived after a newer one: every rejection is
        # logged (SERVICE.md)
        self.events("rejected", f"{self.topics.house_state}: time {obs.time.isoformat()} is "
                                f"not newer than the observation held ({held.isoformat()})")

    def _connection(self, connected: bool, detail: str) -> None:
        self.events("reconnect" if connected else "disconnect", detail)

    # ----------------------------------------------------------- the loop's thread

    def observe(self, now: pd.Timestamp) -> Observation:
        if self.stop.is_set():
            raise Stopped
        deadline = time.monotonic() + self.observe_wait_s
        with self._held:
            while self._newest_time is None or self._newest_time < now:
                if self.stop.is_set():
                    raise Stopped
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._held.wait(min(left, STOP_CHECK_S))
            payload, when = self._newest, self._newest_time
        if payload is None or when is None or (self._used is not None and when <= self._used):
            self.events("fallback", f"step {now.isoformat()}: no new observation within "
                                    f"{self.observe_wait_s:.3g} s: every reading missing")
            self.last = missing_observation(now)
            return self.last
        obs, reasons = parse_observation(payload, now, self.step_s, self.e_bat_max_wh, self.tz)
        for why in reasons:
            self.events("rejected", f"{self.topics.house_state}: {why}")
        if obs is None:
            self.last = missing_observation(now)
            return self.last
        self._used = when
        self.last = obs
        return obs

    def apply(self, command: Command, now: pd.Timestamp) -> Ack:
        if self.link is None:
            raise RuntimeError("RemotePlant.apply before connect")
        self.link.publish(self.topics.command, command_payload(command, now), qos=1)
        return Ack(command, now)
