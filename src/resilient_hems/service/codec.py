"""What the service and a house say over MQTT (SERVICE.md): every topic (:class:`Topics`),
and the payloads as pure functions from the loop's vocabulary (``messages``) to bytes and
back; the simulated house's truth of a step (``house/truth``) from the step record's
simulation-only columns (``sim.record.SIM_ONLY``).

The parsers read what came off the wire, so they never raise: a payload that cannot be
used is None, a field that cannot be used is a missing reading, and every rejection is a
reason in the returned list (for the caller to log with the topic), because a house that
sends garbage must cost the controller one reading, never the loop.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, tzinfo
from enum import StrEnum
from typing import Any

import pandas as pd

from resilient_hems.messages import (
    Command,
    Decision,
    DecisionSource,
    GridStatus,
    Observation,
    Served,
    StateEstimate,
    StateSource,
)
from resilient_hems.sim.plant import PlantStep
from resilient_hems.sim.record import DTYPES, NO_PV_FORECAST, SIM_ONLY, Col, step_record

PREFIX = "hems"
DISCOVERY_PREFIX = "homeassistant"  # Home Assistant's default discovery prefix
ONLINE = b"online"
OFFLINE = b"offline"

T_FR_RANGE_C = (-30.0, 60.0)
T_HOUSE_RANGE_C = (-40.0, 70.0)
E_BAT_RANGE_CAPACITIES = 10.0  # a battery reading above 10 x its capacity is no reading
RATE_RANGE = (1.0, 10.0)  # x_bat, as [battery] fast_charge_factor allows
CIRCUITS = ("fridge_circuit", "secondary_circuit")  # the switches Home Assistant shows

_HOUSE_ID = re.compile(r"[A-Za-z0-9_-]+", re.ASCII)
_ABSENT = object()
_GRID_VALUES = frozenset(g.value for g in GridStatus)
_SHOWN_CHARS = 40  # a rejected value is quoted up to this length: the wire is not trusted
Reasons = list[str]
Tz = str | tzinfo | None


@dataclass(frozen=True)
class Topics:
    """Every topic of one house, from its ``house_id`` (SERVICE.md's table), so no topic
    string is spelled twice; ``house_id`` is checked here because it becomes part of
    topic names, and a ``/``, ``+`` or ``#`` in it would silently address other topics."""

    house_id: str = "house"
    prefix: str = field(init=False)
    house_state: str = field(init=False)
    house_clock: str = field(init=False)
    house_availability: str = field(init=False)
    command: str = field(init=False)
    service_availability: str = field(init=False)
    service_status: str = field(init=False)
    storm_watch: str = field(init=False)
    house_truth: str = field(init=False)
    house_grid_set: str = field(init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.house_id, str) or not _HOUSE_ID.fullmatch(self.house_id):
            raise ValueError(f"house_id {self.house_id!r}: a house id is one or more ASCII "
                             "letters, digits, '_' and '-'")
        prefix = f"{PREFIX}/{self.house_id}"
        names = {"prefix": prefix, "house_state": f"{prefix}/house/state",
                 "house_clock": f"{prefix}/house/clock",
                 "house_availability": f"{prefix}/house/availability",
                 "command": f"{prefix}/command",
                 "service_availability": f"{prefix}/service/availability",
                 "service_status": f"{prefix}/service/status",
                 "storm_watch": f"{prefix}/storm_watch",
                 "house_truth": f"{prefix}/house/truth",
                 "house_grid_set": f"{prefix}/house/grid/set"}
        for name, topic in names.items():
            object.__setattr__(self, name, topic)

    def circuit_set(self, circuit: str) -> str:
        """Where Home Assistant's switch for ``circuit`` (one of :data:`CIRCUITS`) sends
        ``ON``/``OFF``."""
        if circuit not in CIRCUITS:
            raise ValueError(f"circuit {circuit!r}: one of {', '.join(CIRCUITS)}")
        return f"{self.prefix}/service/set/{circuit}"

    def discovery(self, component: str, object_id: str) -> str:
        """Home Assistant's discovery config topic of one entity of this house."""
        return f"{DISCOVERY_PREFIX}/{component}/{self.house_id}_{object_id}/config"


@dataclass(frozen=True)
class HouseClock:
    """The house's simulated time (``house/clock``): the start of its current step, the
    step's length [s] and how many times faster than the wall clock it runs."""

    time: pd.Timestamp
    step_s: int
    speed: float


@dataclass(frozen=True)
class StormWatch:
    """A storm warning (``storm_watch``): when the outage is expected; None: no warning."""

    outage_at: pd.Timestamp | None


class ServiceMode(StrEnum):
    """The service's mode (``service/status``, the plan's ``mode``, the status page)."""

    STARTING = "starting"  # no step run yet
    NORMAL = "normal"  # the grid up, no outage expected within the horizon
    STORM_WATCH = "storm watch"  # the grid up, an outage expected within the horizon
    OUTAGE = "outage"  # the grid down (or not reported up)


@dataclass(frozen=True)
class GridSwitch:
    """The simulated house's grid switch (``house/grid/set``): the grid it is set to from
    its next step on; None: no switch, the scenario's ``[grid]`` timeline."""

    grid: GridStatus | None


# ---------------------------------------------------------------------------- writing


def observation_payload(obs: Observation) -> bytes:
    """``house/state``: NaN readings are ``null`` (strict JSON has no NaN) and a sensor the
    house lacks (None) is left out, so :func:`parse_observation` gives ``obs`` back."""
    doc: dict[str, Any] = {
        "time": _time_text(obs.time),
        "t_fr_c": _number_or_null(obs.t_fr_c), "t_fr_age_s": _number_or_null(obs.t_fr_age_s),
        "e_bat_wh": _number_or_null(obs.e_bat_wh),
        "e_bat_age_s": _number_or_null(obs.e_bat_age_s),
        "pv_last_wh": _number_or_null(obs.pv_last_wh), "grid": GridStatus(obs.grid).value,
    }
    if obs.t_house_c is not None:
        doc["t_house_c"] = _number_or_null(obs.t_house_c)
    if obs.pv_w is not None:
        doc["pv_w"] = _number_or_null(obs.pv_w)
    s = obs.served
    doc["served"] = None if s is None else {
        "fridge_on": int(s.fridge_on), "secondary_on": int(s.secondary_on),
        "charge_wh": _number_or_null(s.charge_wh),
        "discharge_wh": _number_or_null(s.discharge_wh),
        "battery_full": bool(s.battery_full)}
    return _dumps(doc)


def command_payload(cmd: Command, time: pd.Timestamp) -> bytes:
    """``command``: ``cmd`` for the step starting at ``time`` (``expires_at`` null: a
    command that never expires)."""
    return _dumps({
        "time": _time_text(time),
        "expires_at": None if cmd.expires_at is None else _time_text(cmd.expires_at),
        "u_fr": int(cmd.u_fr), "u_s": int(cmd.u_s), "charge": int(cmd.charge),
        "rate": float(cmd.rate), "discharge": int(cmd.discharge)})


def clock_payload(clock: HouseClock) -> bytes:
    """``house/clock``."""
    return _dumps({"time": _time_text(clock.time), "step_s": int(clock.step_s),
                   "speed": float(clock.speed)})


def storm_watch_payload(watch: StormWatch) -> bytes:
    """``storm_watch``: ``{"outage_at": T}``, or ``{}`` for no warning."""
    if watch.outage_at is None:
        return _dumps({})
    return _dumps({"outage_at": _time_text(watch.outage_at)})


def grid_set_payload(switch: GridSwitch) -> bytes:
    """``house/grid/set``: ``{"grid": "up"}``/``{"grid": "down"}``, or ``{}`` for the
    scenario's timeline."""
    return _dumps({} if switch.grid is None else {"grid": GridStatus(switch.grid).value})


def status_payload(mode: str, last_step: pd.Timestamp | None) -> bytes:
    """``service/status``: the service's mode and the start of the last step it ran
    (null: none yet), for Home Assistant's mode sensor."""
    return _dumps({"mode": mode,
                   "last_step": None if last_step is None else _time_text(last_step)})


# ---------------------------------------------------------------------------- reading


def parse_observation(payload: bytes, expected_time: pd.Timestamp | None, step_s: int,
                      e_bat_max_wh: float, tz: Tz = None) -> tuple[Observation | None, Reasons]:
    """The observation in ``payload``, read for the step starting at ``expected_time``
    (None: any time), with its time in ``tz`` (None: the offset it came with); the
    battery's capacity ``e_bat_max_wh`` bounds its reading. None when the payload is not
    a JSON object, has no valid ``time`` or is older than ``expected_time`` by more than
    ``step_s``; otherwise each unusable field is a missing reading, with a reason."""
    obj, reason = _json_object(payload)
    if obj is None:
        return None, [reason]
    time, why = _time(obj.get("time", _ABSENT), tz)
    if time is None:
        return None, [f"time: {why}"]
    if expected_time is not None and time < expected_time - pd.Timedelta(seconds=step_s):
        return None, [f"stale: time {time.isoformat()} is more than one step ({step_s} s) "
                      f"before the step at {expected_time.isoformat()}"]
    reasons: Reasons = []
    inf = math.inf
    e_hi_wh = E_BAT_RANGE_CAPACITIES * e_bat_max_wh
    obs = Observation(
        time=time,
        t_fr_c=_reading(obj, "t_fr_c", *T_FR_RANGE_C, reasons),
        e_bat_wh=_reading(obj, "e_bat_wh", 0.0, e_hi_wh, reasons),
        t_fr_age_s=_reading(obj, "t_fr_age_s", 0.0, inf, reasons),
        e_bat_age_s=_reading(obj, "e_bat_age_s", 0.0, inf, reasons),
        pv_last_wh=_reading(obj, "pv_last_wh", 0.0, inf, reasons),
        served=_served(obj.get("served", _ABSENT), reasons),
        grid=_grid(obj.get("grid", _ABSENT), reasons),
        t_house_c=_sensor(obj, "t_house_c", *T_HOUSE_RANGE_C, reasons),
        pv_w=_sensor(obj, "pv_w", 0.0, inf, reasons))
    return obs, reasons


def parse_command(payload: bytes,
                  tz: Tz = None) -> tuple[tuple[Command, pd.Timestamp] | None, Reasons]:
    """The command in ``payload`` and the start of the step it was computed for. A house
    cannot apply half a command, so any unusable field rejects it whole (None), with a
    reason for each."""
    obj, reason = _json_object(payload)
    if obj is None:
        return None, [reason]
    reasons: Reasons = []
    time = _required_time(obj, "time", tz, reasons)
    expires_at = None
    if "expires_at" not in obj:
        reasons.append("expires_at: absent (null: a command that never expires)")
    elif obj["expires_at"] is not None:
        expires_at = _required_time(obj, "expires_at", tz, reasons)
        if expires_at is not None and time is not None and expires_at <= time:
            reasons.append(f"expires_at: {expires_at.isoformat()} is not after time "
                           f"{time.isoformat()}")
    flags = {key: _required(obj, key, _flag, reasons)
             for key in ("u_fr", "u_s", "charge", "discharge")}
    rate = _required(obj, "rate", lambda v: _number(v, *RATE_RANGE), reasons)
    if reasons or time is None:
        return None, reasons
    cmd = Command(u_fr=flags["u_fr"], u_s=flags["u_s"], charge=flags["charge"], rate=rate,
                  discharge=flags["discharge"], expires_at=expires_at)
    return (cmd, time), reasons


def parse_clock(payload: bytes, tz: Tz = None) -> tuple[HouseClock | None, Reasons]:
    """The house's clock in ``payload``; None, with reasons, unless every field is valid
    (a step length or speed that is half right would put the service on the wrong step)."""
    obj, reason = _json_object(payload)
    if obj is None:
        return None, [reason]
    reasons: Reasons = []
    time = _required_time(obj, "time", tz, reasons)
    step_s = _required(obj, "step_s", _step_length_s, reasons)
    speed = _required(obj, "speed", lambda v: _number(v, 0.0, math.inf, lo_open=True),
                      reasons)
    if reasons or time is None:
        return None, reasons
    return HouseClock(time=time, step_s=step_s, speed=speed), reasons


def parse_storm_watch(payload: bytes, tz: Tz = None) -> tuple[StormWatch | None, Reasons]:
    """The storm warning in ``payload``: ``{"outage_at": T}``; ``{}``, a null
    ``outage_at`` or an empty payload (the retained warning deleted) mean no warning.
    None, with a reason, when it is none of these: the caller keeps what it knew."""
    if payload == b"":
        return StormWatch(None), []
    obj, reason = _json_object(payload)
    if obj is None:
        return None, [reason]
    if obj.get("outage_at") is None:
        return StormWatch(None), []
    reasons: Reasons = []
    outage_at = _required_time(obj, "outage_at", tz, reasons)
    return (None if outage_at is None else StormWatch(outage_at)), reasons


def parse_grid_set(payload: bytes) -> tuple[GridSwitch | None, Reasons]:
    """The grid switch in ``payload``: ``{"grid": "up"}`` or ``{"grid": "down"}``; ``{}``,
    a null ``grid`` or an empty payload (the retained switch deleted) mean the scenario's
    timeline. None, with a reason, when it is none of these: the house keeps what it had
    (a grid the house half understood must not cut a house off, nor give it a grid)."""
    if payload == b"":
        return GridSwitch(None), []
    obj, reason = _json_object(payload)
    if obj is None:
        return None, [reason]
    value = obj.get("grid")
    if value is None:
        return GridSwitch(None), []
    if isinstance(value, str) and value in _GRID_VALUES:
        return GridSwitch(GridStatus(value)), []
    return None, [f"grid: not 'up' or 'down': {_show(value)}"]


# ------------------------------------------------------------------ Home Assistant


_SENSORS: tuple[tuple[str, str, str, str, str | None, str | None], ...] = (
    # object id, name, topic (a Topics field), JSON key, unit, device class
    ("fridge_temperature", "Fridge temperature", "house_state", "t_fr_c", "°C",
     "temperature"),
    ("battery_energy", "Battery energy", "house_state", "e_bat_wh", "Wh", "energy_storage"),
    ("pv_power", "PV power", "house_state", "pv_w", "W", "power"),
    ("indoor_temperature", "Indoor temperature", "house_state", "t_house_c", "°C",
     "temperature"),
    ("grid_status", "Grid", "house_state", "grid", None, "enum"),
    ("mode", "Mode", "service_status", "mode", None, None),
)
_SWITCHES = (("fridge_circuit", "Fridge circuit", "fridge_on"),
             ("secondary_circuit", "Secondary circuit", "secondary_on"))


def discovery_messages(topics: Topics, device_name: str) -> list[tuple[str, bytes]]:
    """Home Assistant MQTT discovery: (topic, payload) of each entity's config, to be
    published retained so Home Assistant finds them whenever it starts. Every entity is
    available while the service is (``service/availability``); a value that is null or
    absent renders ``None``, which Home Assistant shows as unknown. The switches show
    what the house served over its last step; what Home Assistant sends on their command
    topic is not acted on yet (SERVICE.md)."""
    device = {"identifiers": [f"resilient_hems_{topics.house_id}"], "name": device_name,
              "manufacturer": "resilient-hems", "model": "home energy management"}
    common = {"availability_topic": topics.service_availability,
              "payload_available": ONLINE.decode(),
              "payload_not_available": OFFLINE.decode(), "device": device}
    messages: list[tuple[str, bytes]] = []
    for object_id, name, topic, key, unit, device_class in _SENSORS:
        config: dict[str, Any] = {
            "name": name, "unique_id": f"{topics.house_id}_{object_id}",
            "state_topic": getattr(topics, topic),
            "value_template": f"{{{{ value_json.get('{key}') }}}}", **common}
        if unit is not None:
            config |= {"unit_of_measurement": unit, "state_class": "measurement"}
        if device_class is not None:
            config["device_class"] = device_class
        if device_class == "enum":
            config["options"] = [g.value for g in GridStatus]
        messages.append((topics.discovery("sensor", object_id), _dumps(config)))
    for object_id, name, key in _SWITCHES:
        config = {
            "name": name, "unique_id": f"{topics.house_id}_{object_id}",
            "state_topic": topics.house_state,
            "value_template": (f"{{{{ value_json.served.{key} if value_json.served "
                               "else None }}"),
            "state_on": "1", "state_off": "0",
            "command_topic": topics.circuit_set(object_id),
            "payload_on": "ON", "payload_off": "OFF", "optimistic": False, "qos": 1,
            "device_class": "outlet", **common}
        messages.append((topics.discovery("switch", object_id), _dumps(config)))
    return messages


# ------------------------------------------------------- the simulated house's truth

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


# ---------------------------------------------------------------------------- helpers


def _dumps(doc: dict[str, Any]) -> bytes:
    return json.dumps(doc, allow_nan=False, ensure_ascii=False,
                      separators=(",", ":")).encode("utf-8")


def _number_or_null(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _time_text(time: pd.Timestamp) -> str:
    """ISO 8601 with the UTC offset; a time without a zone is a bug of the caller (the
    other side could not tell which instant it is), so it raises."""
    time = pd.Timestamp(time)
    if time.tzinfo is None:
        raise ValueError(f"time {time} has no time zone: the wire needs a UTC offset")
    return time.isoformat()


def _show(value: object) -> str:
    text = repr(value)
    return text if len(text) <= _SHOWN_CHARS else text[:_SHOWN_CHARS] + "..."


def _type(value: object) -> str:
    return {dict: "object", list: "array", str: "string", bool: "boolean",
            type(None): "null"}.get(type(value), "number")


def _json_object(payload: bytes) -> tuple[dict[str, Any] | None, str]:
    try:
        doc = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError, AttributeError) as e:
        return None, f"not JSON: {type(e).__name__}: {_show(str(e))}"
    if not isinstance(doc, dict):
        return None, f"not a JSON object: {_type(doc)}"
    return doc, ""


def _time(value: object, tz: Tz) -> tuple[pd.Timestamp | None, str]:
    """An ISO 8601 time with its UTC offset (not pandas' free parsing, which reads
    ``"now"`` as the parser's clock), in ``tz`` if given."""
    if value is _ABSENT:
        return None, "absent"
    if not isinstance(value, str):
        return None, f"wrong type ({_type(value)}, expected an ISO 8601 string)"
    try:
        dt = datetime.fromisoformat(value)
    except ValueError:
        return None, f"not an ISO 8601 time: {_show(value)}"
    if dt.utcoffset() is None:
        return None, f"no UTC offset: {_show(value)}"
    try:
        time = pd.Timestamp(dt).as_unit("ns")
        return (time if tz is None else time.tz_convert(tz)), ""
    except (ValueError, OverflowError):
        return None, f"out of range: {_show(value)}"


def _number(value: object, lo: float, hi: float,
            lo_open: bool = False) -> tuple[float | None, str]:
    """A finite JSON number in [lo, hi] (``(lo, hi]`` if ``lo_open``); true is not 1."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None, f"wrong type ({_type(value)}, expected a number)"
    try:
        x = float(value)
    except OverflowError:
        return None, f"out of range: {_show(value)}"
    if not math.isfinite(x):
        return None, f"not a finite number: {x}"
    if x < lo or x > hi or (lo_open and x == lo):
        bound = f"> {lo:g}" if lo_open else f">= {lo:g}"
        wanted = bound if hi == math.inf else f"{lo:g}..{hi:g}"
        return None, f"out of range ({wanted}): {_show(value)}"
    return x, ""


def _flag(value: object) -> tuple[int | None, str]:
    """0 or 1, as a JSON integer (true/false are not 0/1, 1.0 is not 1)."""
    if isinstance(value, bool) or not isinstance(value, int):
        return None, f"wrong type ({_type(value)}, expected 0 or 1)"
    if value not in (0, 1):
        return None, f"out of range (0 or 1): {_show(value)}"
    return value, ""


def _step_length_s(value: object) -> tuple[int | None, str]:
    if isinstance(value, bool) or not isinstance(value, int):
        return None, f"wrong type ({_type(value)}, expected an integer)"
    if value <= 0:
        return None, f"out of range (> 0): {_show(value)}"
    return value, ""


def _required(obj: dict[str, Any], key: str, check: Callable[[object], tuple[Any, str]],
              reasons: Reasons) -> Any:
    value = obj.get(key, _ABSENT)
    if value is _ABSENT:
        reasons.append(f"{key}: absent")
        return None
    x, why = check(value)
    if x is None:
        reasons.append(f"{key}: {why}")
    return x


def _required_time(obj: dict[str, Any], key: str, tz: Tz,
                   reasons: Reasons) -> pd.Timestamp | None:
    time, why = _time(obj.get(key, _ABSENT), tz)
    if time is None:
        reasons.append(f"{key}: {why}")
    return time


def _reading(obj: dict[str, Any], key: str, lo: float, hi: float, reasons: Reasons) -> float:
    """A reading every house sends: null is the house saying it has none (NaN, no
    rejection); absent or unusable is NaN with a reason."""
    value = obj.get(key, _ABSENT)
    if value is _ABSENT:
        reasons.append(f"{key}: absent")
        return math.nan
    if value is None:
        return math.nan
    x, why = _number(value, lo, hi)
    if x is None:
        reasons.append(f"{key}: {why}")
        return math.nan
    return x


def _sensor(obj: dict[str, Any], key: str, lo: float, hi: float,
            reasons: Reasons) -> float | None:
    """A reading of a sensor not every house has: absent is None (no such sensor)."""
    if key not in obj:
        return None
    return _reading(obj, key, lo, hi, reasons)


def _grid(value: object, reasons: Reasons) -> GridStatus:
    """Absent or null: the house does not say, so the grid is down (``Observation``'s
    default); anything but "up"/"down" is down too, with a reason."""
    if value is _ABSENT or value is None:
        return GridStatus.DOWN
    if isinstance(value, str) and value in _GRID_VALUES:
        return GridStatus(value)
    reasons.append(f"grid: not 'up' or 'down': {_show(value)}")
    return GridStatus.DOWN


def _served(value: object, reasons: Reasons) -> Served | None:
    """Absent or null: no step yet (None). Malformed: None too (nothing known served),
    with a reason for each bad field; ``battery_full`` may be left out (false)."""
    if value is _ABSENT or value is None:
        return None
    if not isinstance(value, dict):
        reasons.append(f"served: wrong type ({_type(value)}, expected an object)")
        return None
    bad: Reasons = []
    fridge_on = _required(value, "fridge_on", _flag, bad)
    secondary_on = _required(value, "secondary_on", _flag, bad)
    energy = {key: _required(value, key, lambda v: _number(v, 0.0, math.inf), bad)
              for key in ("charge_wh", "discharge_wh")}
    full = value.get("battery_full", False)
    if not isinstance(full, bool):
        bad.append(f"battery_full: wrong type ({_type(full)}, expected true or false)")
    if bad:
        reasons.extend(f"served.{why}" for why in bad)
        return None
    return Served(fridge_on=fridge_on, secondary_on=secondary_on,
                  charge_wh=energy["charge_wh"], discharge_wh=energy["discharge_wh"],
                  battery_full=full)
