"""The MQTT link against a real mosquitto (tests/service/conftest.py): QoS 1 delivery,
availability (retained online, the last will, a clean offline), reconnecting after the
broker restarts, topics not subscribed to, credentials, and Home Assistant discovery."""

from __future__ import annotations

import json
import logging
import os
import queue
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pytest

import resilient_hems
from resilient_hems.messages import Command
from resilient_hems.service.codec import (
    OFFLINE,
    ONLINE,
    Topics,
    command_payload,
    discovery_messages,
    parse_command,
)
from resilient_hems.service.mqtt import MqttError, MqttLink, parse_broker_url

WAIT_S = 5.0
T0 = pd.Timestamp("2017-09-11T00:00:00-04:00")


class Inbox:
    """What a link's handler received, for a test to wait on (the handler runs in paho's
    thread)."""

    def __init__(self) -> None:
        self._q: queue.Queue[tuple[str, bytes]] = queue.Queue()

    def __call__(self, topic: str, payload: bytes) -> None:
        self._q.put((topic, payload))

    def get(self, timeout_s: float = WAIT_S) -> tuple[str, bytes]:
        try:
            return self._q.get(timeout=timeout_s)
        except queue.Empty:
            pytest.fail(f"no message within {timeout_s} s")

    def until(self, wanted: Callable[[str, bytes], bool],
              timeout_s: float = WAIT_S) -> tuple[str, bytes]:
        """The first message ``wanted`` accepts, skipping others."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                message = self._q.get(timeout=left)
            except queue.Empty:
                break
            if wanted(*message):
                return message
        pytest.fail(f"no such message within {timeout_s} s")

    def empty(self) -> bool:
        return self._q.empty()


def link(url: str, name: str, topics: Topics, subscriptions: tuple[str, ...] = (),
         inbox: Inbox | None = None, **kwargs: object) -> MqttLink:
    """A connected link with client id ``name`` and availability ``<prefix>/<name>``."""
    out = MqttLink(url, client_id=name, availability_topic=f"{topics.prefix}/{name}",
                   subscriptions=subscriptions, on_message=inbox, **kwargs)
    out.wait_connected(WAIT_S)
    return out


def wait_until(condition: Callable[[], bool], what: str, timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"not {what} within {timeout_s} s")
        time.sleep(0.02)


def test_a_command_goes_through_the_broker_at_qos_1(broker_url):
    topics, inbox = Topics("qos1"), Inbox()
    cmd = Command(u_fr=1, u_s=0, expires_at=T0 + pd.Timedelta(minutes=20))
    with link(broker_url, "house", topics, (topics.command,), inbox), \
            link(broker_url, "service", topics) as service:
        service.publish(topics.command, command_payload(cmd, T0))
        topic, payload = inbox.get()
    assert topic == topics.command
    assert parse_command(payload) == ((cmd, T0), [])


def test_online_is_retained_for_a_late_subscriber_and_close_leaves_offline(broker_url):
    topics = Topics("availability")
    service = link(broker_url, "service", topics)
    late = Inbox()
    with link(broker_url, "watcher", topics, (f"{topics.prefix}/service",), late):
        assert late.get() == (f"{topics.prefix}/service", ONLINE)
        service.close()
        assert late.get() == (f"{topics.prefix}/service", OFFLINE)
    later = Inbox()
    with link(broker_url, "watcher2", topics, (f"{topics.prefix}/service",), later):
        assert later.get() == (f"{topics.prefix}/service", OFFLINE)


CHILD = """
import sys, time
from resilient_hems.service.mqtt import MqttLink
link = MqttLink(sys.argv[1], client_id="house", availability_topic=sys.argv[2])
link.wait_connected(10)
print("connected", flush=True)
time.sleep(60)
"""


def test_the_last_will_says_offline_when_a_client_is_killed(broker_url):
    topics, inbox = Topics("will"), Inbox()
    src = str(Path(resilient_hems.__file__).parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([src, os.environ.get("PYTHONPATH", "")])}
    child = subprocess.Popen([sys.executable, "-c", CHILD, broker_url,
                              topics.house_availability], stdout=subprocess.PIPE, env=env,
                             text=True)
    try:
        assert child.stdout is not None
        assert child.stdout.readline() == "connected\n"
        with link(broker_url, "service", topics, (topics.house_availability,), inbox):
            assert inbox.get() == (topics.house_availability, ONLINE)
            child.send_signal(signal.SIGKILL)
            assert inbox.get() == (topics.house_availability, OFFLINE)
    finally:
        child.kill()
        child.wait()


def test_a_client_back_under_its_id_gets_what_was_sent_while_it_was_away(broker_url):
    """The persistent session: a house restarted within the session's expiry misses no
    command."""
    topics, inbox = Topics("session"), Inbox()
    link(broker_url, "house", topics, (topics.command,), Inbox()).close()
    with link(broker_url, "service", topics) as service:
        service.publish(topics.command, b'{"n": 1}')
        with link(broker_url, "house", topics, (topics.command,), inbox):
            assert inbox.get() == (topics.command, b'{"n": 1}')


def test_a_restarted_persistent_broker_delivers_what_was_published_while_it_was_down(
        persistent_broker):
    topics, inbox, events = Topics("restart"), Inbox(), []
    house = link(persistent_broker.url, "house", topics, (topics.command,), inbox,
                 on_connection=lambda up, detail: events.append(up))
    service = link(persistent_broker.url, "service", topics)
    with house, service:
        service.publish(topics.command, b'{"n": 1}')
        assert inbox.get() == (topics.command, b'{"n": 1}')
        persistent_broker.stop()
        wait_until(lambda: not house.is_connected and not service.is_connected,
                   "disconnected")
        service.publish(topics.command, b'{"n": 2}')  # queued by paho
        persistent_broker.restart()
        assert inbox.get() == (topics.command, b'{"n": 2}')
        wait_until(lambda: house.is_connected, "reconnected")
    assert events == [True, False, True]


def test_a_broker_that_forgot_everything_gets_the_subscriptions_and_online_again(broker):
    topics, inbox = Topics("forgot"), Inbox()
    with link(broker.url, "house", topics, (topics.command,), inbox) as house, \
            link(broker.url, "service", topics) as service:
        broker.restart()  # no persistence: sessions and retained messages are gone
        wait_until(lambda: house.is_connected and service.is_connected, "reconnected")
        service.publish(topics.command, b"{}")
        assert inbox.get() == (topics.command, b"{}")
        late = Inbox()
        with link(broker.url, "watcher", topics, (f"{topics.prefix}/house",), late):
            assert late.get() == (f"{topics.prefix}/house", ONLINE)


def test_a_message_on_a_topic_not_subscribed_to_is_logged_and_ignored(broker_url, caplog):
    """The broker still holds an old subscription of the client's persistent session (a
    service restarted with fewer topics): its messages reach the client, which drops
    them."""
    topics, inbox = Topics("unsubscribed"), Inbox()
    old = topics.storm_watch
    link(broker_url, "service", topics, (topics.house_state, old), Inbox()).close()
    caplog.set_level(logging.WARNING, logger="resilient_hems.service.mqtt")
    with link(broker_url, "service", topics, (topics.house_state,), inbox), \
            link(broker_url, "house", topics) as house:
        house.publish(old, b"{}")
        house.publish(topics.house_state, b"{}")
        assert inbox.get() == (topics.house_state, b"{}")
        assert inbox.empty()
    assert any(old in r.getMessage() and "did not subscribe" in r.getMessage()
               for r in caplog.records)


def test_a_handler_that_raises_is_logged_and_the_link_goes_on(broker_url, caplog):
    topics, inbox = Topics("raises"), Inbox()

    def handler(topic: str, payload: bytes) -> None:
        if payload == b"bad":
            raise ValueError("bad payload")
        inbox(topic, payload)

    with link(broker_url, "house", topics, (topics.command,), handler), \
            link(broker_url, "service", topics) as service:
        service.publish(topics.command, b"bad")
        service.publish(topics.command, b"good")
        assert inbox.get() == (topics.command, b"good")
    assert any("handler failed" in r.getMessage() for r in caplog.records)


def test_a_broker_with_passwords_refuses_a_wrong_one_clearly_and_takes_the_right_one(
        auth_broker):
    topics = Topics("auth")
    (user, password), = auth_broker.users.items()
    wrong = MqttLink(auth_broker.url, client_id="house", availability_topic="a",
                     username=user, password="wrong")
    try:
        with pytest.raises(MqttError, match=r"refused the connection: .*(user name|author)"):
            wrong.wait_connected(WAIT_S)
    finally:
        wrong.close()
    anonymous = MqttLink(auth_broker.url, client_id="house", availability_topic="a")
    try:
        with pytest.raises(MqttError, match="refused"):
            anonymous.wait_connected(WAIT_S)
    finally:
        anonymous.close()
    url = auth_broker.url.replace("://", f"://{user}:{password.replace(' ', '%20')}@")
    with link(url, "house", topics) as house:
        assert house.is_connected
    with link(auth_broker.url, "house", topics, username=user, password=password) as house:
        assert house.is_connected


def test_no_broker_is_a_timeout_naming_it(broker):
    broker.stop()
    down = MqttLink(broker.url, client_id="house", availability_topic="a")
    try:
        with pytest.raises(TimeoutError, match=f"127.0.0.1:{broker.port}"):
            down.wait_connected(0.5)
    finally:
        down.close()


def test_discovery_is_retained_and_names_what_home_assistant_needs(broker_url):
    topics = Topics("ha")
    messages = discovery_messages(topics, "Test house")
    with link(broker_url, "service", topics) as service:
        for topic, payload in messages:
            service.publish(topic, payload, retain=True)
    inbox = Inbox()
    with link(broker_url, "home_assistant", topics, ("homeassistant/#",), inbox):
        got = dict(inbox.get() for _ in messages)
    assert got == dict(messages)
    entities = {}
    for topic, payload in got.items():
        _, component, object_id, _ = topic.split("/")
        entities[object_id] = (component, json.loads(payload))
    assert {component for component, _ in entities.values()} == {"sensor", "switch"}
    required = {"name", "unique_id", "state_topic", "value_template", "availability_topic",
                "payload_available", "payload_not_available", "device"}
    for object_id, (component, config) in entities.items():
        assert required <= set(config), object_id
        assert config["unique_id"] == object_id
        assert config["availability_topic"] == topics.service_availability
        assert config["device"]["identifiers"] == ["resilient_hems_ha"]
        assert config["state_topic"] in (topics.house_state, topics.service_status)
        if component == "switch":
            assert config["command_topic"].startswith(f"{topics.prefix}/service/set/")
    units = {object_id: (c.get("unit_of_measurement"), c.get("device_class"))
             for object_id, (_, c) in entities.items()}
    assert units["ha_fridge_temperature"] == ("°C", "temperature")
    assert units["ha_battery_energy"] == ("Wh", "energy_storage")
    assert units["ha_pv_power"] == ("W", "power")
    assert units["ha_indoor_temperature"] == ("°C", "temperature")
    assert set(entities) == {"ha_fridge_temperature", "ha_battery_energy", "ha_pv_power",
                             "ha_indoor_temperature", "ha_grid_status", "ha_mode",
                             "ha_fridge_circuit", "ha_secondary_circuit"}


@pytest.mark.parametrize("url", ["http://host:1883", "mqtt://", "mqtt://host:99999",
                                 "mqtt://host:port", "mqtt://host:1883/path",
                                 "host:1883", "mqtt://user:pw@:1883"])
def test_a_bad_broker_url_says_what_is_expected(url):
    with pytest.raises(ValueError, match=r"broker URL .* expected mqtt://\[user:password@\]"):
        parse_broker_url(url)


def test_a_broker_url_gives_its_parts_and_hides_its_password():
    a = parse_broker_url("mqtts://me:p%40ss@broker.local")
    assert (a.host, a.port, a.tls, a.username, a.password) == (
        "broker.local", 8883, True, "me", "p@ss")
    assert a.shown() == "mqtts://me:***@broker.local:8883"
    assert parse_broker_url("mqtt://127.0.0.1:1884").port == 1884
    with pytest.raises(ValueError) as e:
        parse_broker_url("ftp://me:secret@host")
    assert "secret" not in str(e.value)
