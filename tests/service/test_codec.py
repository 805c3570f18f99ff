"""The MQTT payloads (SERVICE.md): what is written is read back as it was, anything at all
read off the wire is parsed without raising into readings that are missing or in range,
and every kind of rejection comes with its reason."""

from __future__ import annotations

import datetime as dt
import json
import math
from dataclasses import fields
from zoneinfo import ZoneInfo

import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from resilient_hems.messages import Command, GridStatus, Observation, Served
from resilient_hems.service.codec import (
    T_FR_RANGE_C,
    T_HOUSE_RANGE_C,
    GridSwitch,
    HouseClock,
    StormWatch,
    Topics,
    clock_payload,
    command_payload,
    grid_set_payload,
    observation_payload,
    parse_clock,
    parse_command,
    parse_grid_set,
    parse_observation,
    parse_storm_watch,
    status_payload,
    storm_watch_payload,
)

NY = ZoneInfo("America/New_York")
T0 = pd.Timestamp("2017-09-11T00:00:00", tz=NY)
STEP_S = 600
CAPACITY_WH = 2000.0
NAN = math.nan


def same(a: object, b: object) -> bool:
    """Equal, field by field, with NaN equal to NaN."""
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if hasattr(a, "__dataclass_fields__") and type(a) is type(b):
        return all(same(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))
    return a == b and type(a) is type(b)


def parse(doc: dict | bytes, expected: pd.Timestamp | None = T0):
    payload = doc if isinstance(doc, bytes) else json.dumps(doc).encode()
    return parse_observation(payload, expected, STEP_S, CAPACITY_WH, NY)


def valid(**changes: object) -> dict:
    """SERVICE.md's example observation, with ``changes``."""
    doc = {"time": "2017-09-11T00:00:00-04:00", "t_fr_c": 3.2, "t_fr_age_s": 0,
           "e_bat_wh": 1450.0, "e_bat_age_s": 0, "pv_last_wh": 0.0, "grid": "down",
           "t_house_c": 27.1, "pv_w": 0.0,
           "served": {"fridge_on": 1, "secondary_on": 0, "charge_wh": 0.0,
                      "discharge_wh": 12.5, "battery_full": False}}
    return {k: v for k, v in (doc | changes).items() if v is not ...}


# ------------------------------------------------------------------- round trips

times = st.datetimes(dt.datetime(2000, 1, 1), dt.datetime(2040, 1, 1), allow_imaginary=False,
                     timezones=st.sampled_from([NY, dt.UTC,
                                                dt.timezone(dt.timedelta(hours=-5))])
                     ).map(lambda t: pd.Timestamp(t.replace(microsecond=0)))


def readings(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.just(NAN) | st.floats(lo, hi, allow_nan=False)


served = st.none() | st.builds(
    Served, st.integers(0, 1), st.integers(0, 1), st.floats(0, 1e4), st.floats(0, 1e4),
    st.booleans())
observations = st.builds(
    Observation, time=times, t_fr_c=readings(*T_FR_RANGE_C),
    e_bat_wh=readings(0, 10 * CAPACITY_WH), t_fr_age_s=readings(0, 1e6),
    e_bat_age_s=readings(0, 1e6), pv_last_wh=readings(0, 1e4), served=served,
    grid=st.sampled_from(GridStatus), t_house_c=st.none() | readings(*T_HOUSE_RANGE_C),
    pv_w=st.none() | readings(0, 1e5))


@settings(deadline=None)
@given(observations)
def test_an_observation_is_read_back_as_it_was_written(obs):
    payload = observation_payload(obs)
    json.loads(payload, parse_constant=lambda c: pytest.fail(f"not strict JSON: {c}"))
    back, reasons = parse_observation(payload, obs.time, STEP_S, CAPACITY_WH, obs.time.tz)
    assert reasons == []
    assert same(back, obs)
    assert back.time.isoformat() == obs.time.isoformat()


def test_the_example_of_service_md_reads_without_a_reason():
    obs, reasons = parse(valid())
    assert reasons == []
    assert same(obs, Observation(time=T0, t_fr_c=3.2, e_bat_wh=1450.0, pv_last_wh=0.0,
                                 served=Served(1, 0, 0.0, 12.5), grid=GridStatus.DOWN,
                                 t_house_c=27.1, pv_w=0.0))


@pytest.mark.parametrize("expires_at", [T0 + pd.Timedelta(minutes=20), None])
def test_a_command_is_read_back_as_it_was_written(expires_at):
    cmd = Command(u_fr=0, u_s=1, charge=0, rate=2.0, discharge=1, expires_at=expires_at)
    assert parse_command(command_payload(cmd, T0), NY) == ((cmd, T0), [])


def test_the_clock_and_the_storm_watch_are_read_back_as_they_were_written():
    clock = HouseClock(T0, STEP_S, 60.0)
    assert parse_clock(clock_payload(clock), NY) == (clock, [])
    for watch in (StormWatch(T0 + pd.Timedelta(hours=6)), StormWatch(None)):
        assert parse_storm_watch(storm_watch_payload(watch), NY) == (watch, [])


def test_no_warning_is_an_empty_object_a_null_or_a_deleted_retained_message():
    for payload in (b"{}", b'{"outage_at": null}', b""):
        assert parse_storm_watch(payload) == (StormWatch(None), [])


def test_the_grid_switch_is_read_back_and_none_is_the_scenarios_timeline():
    for switch in (GridSwitch(GridStatus.UP), GridSwitch(GridStatus.DOWN), GridSwitch(None)):
        assert parse_grid_set(grid_set_payload(switch)) == (switch, [])
    for payload in (b"{}", b'{"grid": null}', b"", b'{"time": 1}'):
        assert parse_grid_set(payload) == (GridSwitch(None), [])


@pytest.mark.parametrize(("payload", "reason"), [
    (b"down", "not JSON"), (b"[]", "not a JSON object"), (b'{"grid": "UP"}', "grid: not"),
    (b'{"grid": true}', "grid: not"), (b"\xff", "not JSON")])
def test_a_malformed_grid_switch_is_rejected_not_read_as_none(payload, reason):
    switch, reasons = parse_grid_set(payload)
    assert switch is None and len(reasons) == 1 and reasons[0].startswith(reason)


def test_the_status_names_the_mode_and_the_last_step():
    assert json.loads(status_payload("mpc", T0)) == {
        "mode": "mpc", "last_step": "2017-09-11T00:00:00-04:00"}
    assert json.loads(status_payload("starting", None))["last_step"] is None


def test_a_time_without_a_zone_is_not_written():
    obs = Observation(time=pd.Timestamp("2017-09-11"), t_fr_c=3.0, e_bat_wh=1.0)
    with pytest.raises(ValueError, match="no time zone"):
        observation_payload(obs)


# ------------------------------------------------------- nothing read can raise

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.just(10**400) | st.floats()
    | st.text(max_size=30),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                max_size=4),
    max_leaves=12)
KEYS = ["t_fr_c", "t_fr_age_s", "e_bat_wh", "e_bat_age_s", "pv_last_wh", "grid",
        "t_house_c", "pv_w", "served", "expires_at", "u_fr", "u_s", "charge", "rate",
        "discharge", "step_s", "speed", "outage_at"]
time_texts = st.sampled_from(["2017-09-11T00:00:00-04:00", "2017-09-10T23:50:00-04:00",
                              "2017-09-11T04:10:00+00:00", "2017-09-11T00:00:00", "now",
                              "9999-12-31T23:59:59+14:00", "0001-01-01T00:00:00-12:00"])
served_like = st.fixed_dictionaries({}, optional={
    key: json_values | st.integers(-1, 2) | st.floats(-1, 1e4)
    for key in ("fridge_on", "secondary_on", "charge_wh", "discharge_wh", "battery_full")})
objects = st.fixed_dictionaries(
    {}, optional={"time": time_texts | json_values, "served": served_like | json_values,
                  "grid": st.sampled_from(["up", "down", "UP"]) | json_values,
                  "expires_at": time_texts | json_values, "outage_at": time_texts}
) | st.dictionaries(st.sampled_from(KEYS) | st.text(max_size=4),
                    json_values | st.floats(-100, 1e5), max_size=12).map(
    lambda d: {"time": "2017-09-11T00:00:00-04:00", **d})
payloads = (st.binary(max_size=200) | objects.map(lambda d: json.dumps(d).encode())
            | json_values.map(lambda v: json.dumps(v).encode()))


def in_range(x: float, lo: float, hi: float) -> bool:
    return math.isnan(x) or lo <= x <= hi


@settings(deadline=None, max_examples=200)
@given(payloads, st.sampled_from([T0, None]))
def test_an_observation_off_the_wire_never_raises_and_is_missing_or_in_range(payload, when):
    obs, reasons = parse_observation(payload, when, STEP_S, CAPACITY_WH, NY)
    assert all(isinstance(r, str) and r for r in reasons)
    if obs is None:
        assert len(reasons) == 1
        return
    assert in_range(obs.t_fr_c, *T_FR_RANGE_C)
    assert in_range(obs.e_bat_wh, 0, 10 * CAPACITY_WH)
    for x in (obs.t_fr_age_s, obs.e_bat_age_s, obs.pv_last_wh):
        assert in_range(x, 0, math.inf)
    assert obs.t_house_c is None or in_range(obs.t_house_c, *T_HOUSE_RANGE_C)
    assert obs.pv_w is None or in_range(obs.pv_w, 0, math.inf)
    assert isinstance(obs.grid, GridStatus)
    if obs.served is not None:
        s = obs.served
        assert s.fridge_on in (0, 1) and s.secondary_on in (0, 1)
        assert s.charge_wh >= 0 and s.discharge_wh >= 0 and isinstance(s.battery_full, bool)
    assert obs.time.tz is not None


@settings(deadline=None, max_examples=200)
@given(payloads)
def test_a_command_clock_storm_watch_or_grid_switch_off_the_wire_never_raises(payload):
    parsed, reasons = parse_command(payload, NY)
    if parsed is None:
        assert reasons
    else:
        cmd, time = parsed
        assert reasons == [] and {cmd.u_fr, cmd.u_s, cmd.charge, cmd.discharge} <= {0, 1}
        assert 1 <= cmd.rate <= 10 and (cmd.expires_at is None or cmd.expires_at > time)
    clock, reasons = parse_clock(payload, NY)
    assert (clock is None) == bool(reasons)
    if clock is not None:
        assert clock.step_s > 0 and clock.speed > 0
    watch, reasons = parse_storm_watch(payload, NY)
    assert (watch is None) == bool(reasons)
    switch, reasons = parse_grid_set(payload)
    assert (switch is None) == bool(reasons)


# ---------------------------------------------------------------- each rejection


@pytest.mark.parametrize(("payload", "reason"), [
    (b"{", "not JSON"),
    (b"\xff\xfe", "not JSON: UnicodeDecodeError"),
    (b"[1, 2]", "not a JSON object: array"),
    (b'"text"', "not a JSON object: string"),
    (b"3", "not a JSON object: number"),
    (json.dumps(valid(time=...)).encode(), "time: absent"),
    (json.dumps(valid(time=1505102400)).encode(), "time: wrong type (number"),
    (json.dumps(valid(time="now")).encode(), "time: not an ISO 8601 time"),
    (json.dumps(valid(time="2017-09-11T00:00:00")).encode(), "time: no UTC offset"),
    (json.dumps(valid(time="2017-09-10T23:49:59-04:00")).encode(), "stale: "),
])
def test_a_payload_that_is_no_observation_is_none_with_its_reason(payload, reason):
    obs, reasons = parse(payload)
    assert obs is None
    assert len(reasons) == 1 and reasons[0].startswith(reason), reasons


def test_a_time_one_step_old_or_ahead_of_the_step_is_not_stale():
    for time in ("2017-09-10T23:50:00-04:00", "2017-09-11T00:10:00-04:00"):
        obs, reasons = parse(valid(time=time))
        assert obs is not None and reasons == []
    assert parse(valid(time="2000-01-01T00:00:00+00:00"), expected=None)[0] is not None


@pytest.mark.parametrize(("field", "value", "reason"), [
    ("t_fr_c", "3.2", "t_fr_c: wrong type (string"),
    ("t_fr_c", True, "t_fr_c: wrong type (boolean"),
    ("t_fr_c", 75.0, "t_fr_c: out of range (-30..60)"),
    ("t_fr_c", ..., "t_fr_c: absent"),
    ("e_bat_wh", 10 * CAPACITY_WH + 1, "e_bat_wh: out of range (0..20000)"),
    ("e_bat_wh", -1, "e_bat_wh: out of range"),
    ("e_bat_age_s", -5, "e_bat_age_s: out of range (>= 0)"),
    ("t_fr_age_s", 10**400, "t_fr_age_s: out of range"),
    ("pv_last_wh", -0.1, "pv_last_wh: out of range (>= 0)"),
    ("pv_w", [1], "pv_w: wrong type (array"),
    ("t_house_c", 71, "t_house_c: out of range (-40..70)"),
])
def test_an_unusable_reading_is_missing_with_its_reason(field, value, reason):
    obs, reasons = parse(valid(**{field: value}))
    assert obs is not None
    assert math.isnan(getattr(obs, field))
    assert len(reasons) == 1 and reasons[0].startswith(reason), reasons
    assert obs.t_fr_c == 3.2 or field == "t_fr_c"  # the other readings stand


def test_a_non_finite_number_is_missing_with_its_reason():
    obs, reasons = parse(b'{"time": "2017-09-11T00:00:00-04:00", "t_fr_c": NaN, '
                         b'"t_fr_age_s": 0, "e_bat_wh": Infinity, "e_bat_age_s": 0, '
                         b'"pv_last_wh": 0}')
    assert math.isnan(obs.t_fr_c) and math.isnan(obs.e_bat_wh)
    assert reasons == ["t_fr_c: not a finite number: nan", "e_bat_wh: not a finite number: inf"]


def test_null_is_a_missing_reading_without_a_rejection_and_a_sensor_left_out_is_none():
    obs, reasons = parse(valid(t_fr_c=None, t_house_c=None, pv_w=..., served=None))
    assert reasons == []
    assert math.isnan(obs.t_fr_c) and math.isnan(obs.t_house_c)
    assert obs.pv_w is None and obs.served is None


@pytest.mark.parametrize(("served", "reason"), [
    ("yes", "served: wrong type (string"),
    ({"fridge_on": 2, "secondary_on": 0, "charge_wh": 0, "discharge_wh": 0},
     "served.fridge_on: out of range (0 or 1)"),
    ({"fridge_on": True, "secondary_on": 0, "charge_wh": 0, "discharge_wh": 0},
     "served.fridge_on: wrong type (boolean"),
    ({"fridge_on": 1, "secondary_on": 0, "charge_wh": -1, "discharge_wh": 0},
     "served.charge_wh: out of range (>= 0)"),
    ({"fridge_on": 1, "secondary_on": 0, "charge_wh": 0},
     "served.discharge_wh: absent"),
    ({"fridge_on": 1, "secondary_on": 0, "charge_wh": 0, "discharge_wh": 0,
      "battery_full": 1}, "served.battery_full: wrong type (number"),
])
def test_a_malformed_served_is_none_with_its_reason(served, reason):
    obs, reasons = parse(valid(served=served))
    assert obs.served is None
    assert reasons == [reasons[0]] and reasons[0].startswith(reason), reasons


def test_battery_full_may_be_left_out():
    served = {"fridge_on": 0, "secondary_on": 1, "charge_wh": 3.0, "discharge_wh": 0}
    assert parse(valid(served=served))[0].served == Served(0, 1, 3.0, 0.0, False)


def test_a_grid_not_up_or_down_is_down_with_its_reason_and_a_silent_one_down():
    obs, reasons = parse(valid(grid="UP"))
    assert obs.grid is GridStatus.DOWN and reasons == ["grid: not 'up' or 'down': 'UP'"]
    obs, reasons = parse(valid(grid=...))
    assert obs.grid is GridStatus.DOWN and reasons == []
    assert parse(valid(grid="up"))[0].grid is GridStatus.UP


COMMAND = {"time": "2017-09-11T00:00:00-04:00", "expires_at": "2017-09-11T00:20:00-04:00",
           "u_fr": 1, "u_s": 0, "charge": 1, "rate": 1.0, "discharge": 1}


@pytest.mark.parametrize(("changes", "reason"), [
    ({"u_fr": 2}, "u_fr: out of range (0 or 1)"),
    ({"u_s": True}, "u_s: wrong type (boolean"),
    ({"charge": 1.0}, "charge: wrong type (number"),
    ({"rate": 0.5}, "rate: out of range (1..10)"),
    ({"discharge": ...}, "discharge: absent"),
    ({"expires_at": ...}, "expires_at: absent"),
    ({"expires_at": "2017-09-11T00:00:00-04:00"}, "expires_at: 2017-09-11T00:00:00-04:00 is "
                                                  "not after time"),
    ({"time": "2017-09-11"}, "time: no UTC offset"),
])
def test_a_command_with_any_unusable_field_is_rejected_whole(changes, reason):
    doc = {k: v for k, v in (COMMAND | changes).items() if v is not ...}
    parsed, reasons = parse_command(json.dumps(doc).encode())
    assert parsed is None
    assert reasons == [reasons[0]] and reasons[0].startswith(reason), reasons


def test_a_command_that_is_not_json_is_rejected():
    parsed, reasons = parse_command(b"ON")
    assert parsed is None and len(reasons) == 1 and reasons[0].startswith("not JSON")


@pytest.mark.parametrize(("changes", "reason"), [
    ({"step_s": 0}, "step_s: out of range (> 0)"),
    ({"step_s": 600.0}, "step_s: wrong type (number"),
    ({"speed": 0}, "speed: out of range (> 0)"),
    ({"time": ...}, "time: absent"),
])
def test_a_clock_with_any_unusable_field_is_rejected(changes, reason):
    doc = {"time": "2017-09-11T00:00:00-04:00", "step_s": 600, "speed": 1} | changes
    clock, reasons = parse_clock(json.dumps({k: v for k, v in doc.items()
                                             if v is not ...}).encode())
    assert clock is None
    assert reasons == [reasons[0]] and reasons[0].startswith(reason), reasons


def test_a_storm_watch_with_a_bad_time_is_rejected_not_read_as_no_warning():
    watch, reasons = parse_storm_watch(b'{"outage_at": "tomorrow"}')
    assert watch is None and reasons[0].startswith("outage_at: not an ISO 8601 time")


# ------------------------------------------------------------------------ topics


def test_the_topics_of_a_house_are_those_of_service_md():
    t = Topics("house-2_b")
    assert (t.house_state, t.house_clock, t.house_availability, t.command,
            t.service_availability, t.service_status, t.house_truth, t.storm_watch,
            t.house_grid_set) == (
        "hems/house-2_b/house/state", "hems/house-2_b/house/clock",
        "hems/house-2_b/house/availability", "hems/house-2_b/command",
        "hems/house-2_b/service/availability", "hems/house-2_b/service/status",
        "hems/house-2_b/house/truth", "hems/house-2_b/storm_watch",
        "hems/house-2_b/house/grid/set")
    assert t.circuit_set("fridge_circuit") == "hems/house-2_b/service/set/fridge_circuit"
    assert t.discovery("sensor", "mode") == "homeassistant/sensor/house-2_b_mode/config"
    assert Topics().house_state == "hems/house/house/state"


@pytest.mark.parametrize("house_id", ["", "a/b", "a+", "#", "maison é", "a b", "x\n"])
def test_a_bad_house_id_says_what_is_allowed(house_id):
    with pytest.raises(ValueError, match="letters, digits, '_' and '-'"):
        Topics(house_id)


def test_an_unknown_circuit_is_refused():
    with pytest.raises(ValueError, match="fridge_circuit, secondary_circuit"):
        Topics().circuit_set("oven")
