"""The MQTT link of the service and of the house: a thin synchronous wrapper over paho-mqtt
(>= 2.0) whose network thread connects, reconnects and delivers messages, so the step loop
that uses it never blocks on the network and never dies of it.

Design (SERVICE.md, "Topics"):

* MQTT 5 with a persistent session (``clean_start=False`` on every connect, the session
  kept ``session_expiry_s`` by the broker): QoS 1 messages published to a client while it
  is away, for a restart or a network blip, are delivered when it is back; messages it
  publishes while disconnected are queued by paho and sent on reconnect. A broker that
  restarts keeps the sessions only if it persists them (``persistence true``, as Debian's
  mosquitto is set up); so on every (re)connect the link subscribes again and re-publishes
  its retained ``online``, whatever the broker remembers.
* Availability: the last will is ``offline`` (retained, QoS 1) on ``availability_topic``;
  ``online`` is published there on each connect and ``offline`` by :meth:`MqttLink.close`.
* A message on a topic the link did not subscribe to (an old subscription the persistent
  session still holds, say) is logged and ignored; a handler that raises is logged and
  the link goes on.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote, urlsplit

import paho.mqtt.client as paho
from paho.mqtt.enums import CallbackAPIVersion
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties
from paho.mqtt.reasoncodes import ReasonCode
from paho.mqtt.subscribeoptions import SubscribeOptions

from resilient_hems.service.codec import OFFLINE, ONLINE

log = logging.getLogger(__name__)

URL_FORM = "mqtt://[user:password@]host[:port] or mqtts://... (TLS)"
DEFAULT_PORTS = {"mqtt": 1883, "mqtts": 8883}
RECONNECT_MIN_S = 1
RECONNECT_MAX_S = 30  # a broker back after an outage is found within 30 s
CLOSE_TIMEOUT_S = 5.0
CREDENTIAL_CODES = (0x86, 0x87)  # MQTT 5: bad user name or password; not authorized
CREDENTIALS_HINT = " (check the username and password given for the broker)"

MessageHandler = Callable[[str, bytes], None]
ConnectionHandler = Callable[[bool, str], None]


class MqttError(RuntimeError):
    """The broker refused the connection (bad credentials, a client id it rejects)."""


@dataclass(frozen=True)
class BrokerAddress:
    """Where the broker is, from a URL: host, port, whether TLS, and the credentials the
    URL carries (None: none)."""

    host: str
    port: int
    tls: bool
    username: str | None = None
    password: str | None = None

    def shown(self) -> str:
        """The URL without its password, for logs and errors."""
        scheme = "mqtts" if self.tls else "mqtt"
        user = f"{self.username}:***@" if self.username is not None else ""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{scheme}://{user}{host}:{self.port}"


def parse_broker_url(url: str) -> BrokerAddress:
    """``mqtt://[user:password@]host[:port]`` (default port 1883) or ``mqtts://...``
    (TLS, default 8883); user and password percent-encoded. Anything else is a ValueError
    naming the URL (its password masked) and the form expected."""

    def bad(why: str) -> ValueError:
        shown = url
        try:
            parts = urlsplit(url)
            if parts.password is not None:
                shown = url.replace(f":{parts.password}@", ":***@", 1)
        except ValueError:
            pass
        return ValueError(f"broker URL {shown!r}: {why}; expected {URL_FORM}")

    if not isinstance(url, str):
        raise ValueError(f"broker URL {url!r}: not a string; expected {URL_FORM}")
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as e:
        raise bad(str(e)) from None
    if parts.scheme not in DEFAULT_PORTS:
        raise bad(f"scheme {parts.scheme!r} is not mqtt or mqtts")
    if not parts.hostname:
        raise bad("no host")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise bad("a broker URL has no path, query or fragment")
    return BrokerAddress(
        host=parts.hostname, port=port or DEFAULT_PORTS[parts.scheme],
        tls=parts.scheme == "mqtts",
        username=None if parts.username is None else unquote(parts.username),
        password=None if parts.password is None else unquote(parts.password))


class MqttLink:
    """One client's connection to the broker, kept up by paho's network thread.

    ``on_message(topic, payload)`` is called from that thread for each message on
    ``subscriptions`` (QoS 1): it should be quick (hand the message to the step loop),
    since the network waits for it. Those of ``subscriptions`` also in ``latest_only``
    are subscribed at QoS 0: for a retained state of which only the newest counts (the
    house's clock), so the broker keeps none of them for the client while it is away and
    a reconnect brings only the retained one, not a burst of stale ones.
    ``on_connection(connected, detail)``, if given, hears each connect and loss, for a
    service's event log. The link starts connecting when
    built; :meth:`wait_connected` waits for it. Credentials given as arguments win over
    those in the URL; ``ca_file`` is the CA bundle of an ``mqtts://`` broker (None: the
    system's)."""

    def __init__(self, url: str, *, client_id: str, availability_topic: str,
                 subscriptions: Sequence[str] = (), on_message: MessageHandler | None = None,
                 username: str | None = None, password: str | None = None,
                 ca_file: str | Path | None = None, keepalive_s: int = 30,
                 session_expiry_s: int = 3600,
                 on_connection: ConnectionHandler | None = None,
                 latest_only: Sequence[str] = ()) -> None:
        address = parse_broker_url(url)
        if subscriptions and on_message is None:
            raise ValueError("subscriptions need an on_message handler")
        if not set(latest_only) <= set(subscriptions):
            raise ValueError("latest_only topics must be among the subscriptions")
        if ca_file is not None and not address.tls:
            raise ValueError(f"ca_file {ca_file} is for an mqtts:// broker, not "
                             f"{address.shown()}")
        username = username if username is not None else address.username
        password = password if password is not None else address.password
        self.address = address if username is None else BrokerAddress(
            address.host, address.port, address.tls, username, password)
        self.availability_topic = availability_topic
        self.subscriptions = tuple(subscriptions)
        self.latest_only = frozenset(latest_only)
        self._on_message = on_message
        self._on_connection = on_connection
        self._state = threading.Condition()
        self._ready = False  # connected and this connection's subscriptions acknowledged
        self._subscribe_mid: int | None = None
        self._refusal: str | None = None  # the broker's last refusal, until a connect
        self._closed = False

        client = paho.Client(CallbackAPIVersion.VERSION2, client_id=client_id,
                             protocol=paho.MQTTv5)
        client.enable_logger(log.getChild("paho"))
        if username is not None:
            client.username_pw_set(username, password)
        if address.tls:
            client.tls_set(ca_certs=None if ca_file is None else str(ca_file))
        client.will_set(availability_topic, OFFLINE, qos=1, retain=True)
        client.reconnect_delay_set(min_delay=RECONNECT_MIN_S, max_delay=RECONNECT_MAX_S)
        client.on_connect = self._connected
        client.on_disconnect = self._disconnected
        client.on_subscribe = self._subscribed
        client.on_message = self._message
        connect = Properties(PacketTypes.CONNECT)
        connect.SessionExpiryInterval = session_expiry_s
        client.connect_async(address.host, address.port, keepalive=keepalive_s,
                             clean_start=False, properties=connect)
        self._client = client
        client.loop_start()

    # ------------------------------------------------------------------ the API

    @property
    def is_connected(self) -> bool:
        """Connected, with this connection's subscriptions acknowledged."""
        with self._state:
            return self._ready

    def wait_connected(self, timeout_s: float) -> None:
        """Wait until connected and subscribed. Raises :class:`MqttError` at once when
        the broker refuses the connection (it says why), TimeoutError after
        ``timeout_s`` without a connection (the link goes on trying either way)."""
        deadline = time.monotonic() + timeout_s
        with self._state:
            while not self._ready:
                if self._refusal is not None:
                    raise MqttError(f"{self.address.shown()} refused the connection: "
                                    f"{self._refusal}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no connection to {self.address.shown()} within "
                                       f"{timeout_s:g} s (is the broker running there?)")
                self._state.wait(left)

    def publish(self, topic: str, payload: bytes | str, qos: int = 1,
                retain: bool = False) -> None:
        """Send ``payload`` on ``topic``. While disconnected, a QoS 1 message waits in
        paho's queue for the next connection; a QoS 0 one is lost (logged)."""
        if self._closed:
            raise RuntimeError(f"publish on {topic}: the link to {self.address.shown()} "
                               "is closed")
        info = self._client.publish(topic, payload, qos=qos, retain=retain)
        if info.rc == paho.MQTT_ERR_NO_CONN:
            if qos == 0:
                log.warning("not connected to %s: QoS 0 message on %s lost",
                            self.address.shown(), topic)
            else:
                log.debug("not connected: message on %s queued until reconnect", topic)
        elif info.rc != paho.MQTT_ERR_SUCCESS:
            log.error("message on %s not sent: %s", topic, paho.error_string(info.rc))

    def close(self) -> None:
        """Publish ``offline`` (retained) and disconnect cleanly, so the broker does not
        send the last will, then stop the network thread. Messages still queued for a
        broker that is down are lost."""
        if self._closed:
            return
        self._closed = True
        if self._client.is_connected():
            info = self._client.publish(self.availability_topic, OFFLINE, qos=1, retain=True)
            try:
                info.wait_for_publish(CLOSE_TIMEOUT_S)
            except (RuntimeError, ValueError) as e:
                log.warning("offline not published on %s: %s", self.availability_topic, e)
        self._client.disconnect()
        self._client.loop_stop()

    def __enter__(self) -> MqttLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------- paho's callbacks (its thread)

    def _connected(self, client: paho.Client, userdata: object,
                   flags: paho.ConnectFlags, reason: ReasonCode,
                   properties: Properties | None) -> None:
        if reason.is_failure:
            why = str(reason) + (CREDENTIALS_HINT if reason.value in CREDENTIAL_CODES else "")
            log.error("%s refused the connection: %s", self.address.shown(), why)
            with self._state:
                self._refusal = why
                self._state.notify_all()
            self._tell(False, f"refused: {reason}")
            return
        log.info("connected to %s (session kept: %s)", self.address.shown(),
                 flags.session_present)
        with self._state:
            self._refusal = None
            if self.subscriptions:
                _, self._subscribe_mid = client.subscribe(
                    [(topic, SubscribeOptions(qos=0 if topic in self.latest_only else 1))
                     for topic in self.subscriptions])
            else:
                self._ready = True
                self._state.notify_all()
        client.publish(self.availability_topic, ONLINE, qos=1, retain=True)
        self._tell(True, f"connected, session kept: {flags.session_present}")

    def _subscribed(self, client: paho.Client, userdata: object, mid: int,
                    reasons: list[ReasonCode], properties: Properties | None) -> None:
        for topic, reason in zip(self.subscriptions, reasons, strict=False):
            if reason.is_failure:
                log.error("subscription to %s refused by %s: %s", topic,
                          self.address.shown(), reason)
        with self._state:
            if mid == self._subscribe_mid:
                self._ready = True
                self._state.notify_all()

    def _disconnected(self, client: paho.Client, userdata: object,
                      flags: paho.DisconnectFlags, reason: ReasonCode,
                      properties: Properties | None) -> None:
        with self._state:
            was_ready, self._ready = self._ready, False
        if self._closed:
            log.info("disconnected from %s", self.address.shown())
            return
        if was_ready:
            log.warning("lost the connection to %s (%s): reconnecting every %d..%d s",
                        self.address.shown(), reason, RECONNECT_MIN_S, RECONNECT_MAX_S)
            self._tell(False, f"lost: {reason}")

    def _message(self, client: paho.Client, userdata: object,
                 message: paho.MQTTMessage) -> None:
        topic = message.topic
        if not any(paho.topic_matches_sub(sub, topic) for sub in self.subscriptions):
            log.warning("message on %s, a topic this client did not subscribe to: ignored",
                        topic)
            return
        assert self._on_message is not None  # checked when built: subscriptions need it
        try:
            self._on_message(topic, message.payload)
        except Exception:
            log.exception("the handler failed on a message on %s: message dropped", topic)

    def _tell(self, connected: bool, detail: str) -> None:
        if self._on_connection is None:
            return
        try:
            self._on_connection(connected, detail)
        except Exception:
            log.exception("the connection handler failed on %r", detail)
