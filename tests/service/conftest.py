"""Real MQTT brokers for the service's tests: each a ``mosquitto`` of its own on a free
loopback port, configured in the test's tmp folder, so the link is tested against the
broker a house runs, with nothing mocked at the MQTT level."""

from __future__ import annotations

import os
import pwd
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

START_TIMEOUT_S = 5.0
STOP_TIMEOUT_S = 5.0
INSTALL_HINT = "run `bash scripts/install.sh` (it installs Debian's mosquitto)"


def _tool(name: str) -> str:
    """The path of a mosquitto tool: Debian puts the broker in /usr/sbin, often not on a
    user's PATH."""
    found = shutil.which(name) or shutil.which(name, path="/usr/sbin:/usr/local/sbin")
    if found is None:
        pytest.fail(f"{name} is not installed: {INSTALL_HINT}", pytrace=False)
    return found


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Broker:
    """A mosquitto of a test's own (it fails the test, saying how to install one, where
    there is none): ``url``; ``stop()`` (SIGTERM, so a persistent broker
    saves its sessions and retained messages, as on a host's shutdown); ``restart()`` on
    the same port. ``persistence`` keeps sessions and retained messages across restarts;
    ``users`` (name -> password) makes it refuse anyone else."""

    def __init__(self, folder: Path, *, persistence: bool = False,
                 users: dict[str, str] | None = None) -> None:
        self.folder = folder
        self.port = _free_port()
        self.log = folder / "mosquitto.log"
        self.users = dict(users or {})
        lines = [f"listener {self.port} 127.0.0.1",
                 # as root mosquitto would become user "mosquitto", who cannot read the
                 # test's tmp folder; as anyone else this line is ignored
                 f"user {pwd.getpwuid(os.getuid()).pw_name}",
                 f"persistence {'true' if persistence else 'false'}"]
        if persistence:
            lines.append(f"persistence_location {folder}/")
        if self.users:
            passwords = folder / "passwords"
            for i, (name, password) in enumerate(self.users.items()):
                create = ["-c"] if i == 0 else []
                subprocess.run([_tool("mosquitto_passwd"), "-b", *create, str(passwords),
                                name, password], check=True, capture_output=True)
            lines += ["allow_anonymous false", f"password_file {passwords}"]
        else:
            lines.append("allow_anonymous true")
        self.conf = folder / "mosquitto.conf"
        self.conf.write_text("\n".join(lines) + "\n")
        self._proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self) -> None:
        """Start the broker and wait until it accepts connections."""
        with self.log.open("ab") as out:
            self._proc = subprocess.Popen([_tool("mosquitto"), "-c", str(self.conf)],
                                          stdout=out, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                pytest.fail(f"mosquitto exited ({self._proc.returncode}):\n"
                            f"{self.log.read_text()[-2000:]}", pytrace=False)
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.2).close()
                return
            except OSError:
                time.sleep(0.02)
        self.stop()
        pytest.fail(f"mosquitto did not listen on {self.port} within {START_TIMEOUT_S} s:\n"
                    f"{self.log.read_text()[-2000:]}", pytrace=False)

    def stop(self) -> None:
        if self._proc is None:
            return
        self._proc.terminate()
        try:
            self._proc.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._proc = None

    def restart(self) -> None:
        self.stop()
        self.start()


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Broker]:
    """A running broker without persistence: a restart forgets sessions and retained
    messages."""
    b = Broker(tmp_path)
    b.start()
    yield b
    b.stop()


@pytest.fixture
def broker_url(broker: Broker) -> str:
    return broker.url


@pytest.fixture
def persistent_broker(tmp_path: Path) -> Iterator[Broker]:
    """A running broker that keeps sessions and retained messages across a restart."""
    b = Broker(tmp_path, persistence=True)
    b.start()
    yield b
    b.stop()


@pytest.fixture
def auth_broker(tmp_path: Path) -> Iterator[Broker]:
    """A running broker that lets in its ``users`` only (one: ``hems``)."""
    b = Broker(tmp_path, users={"hems": "s3cret pass"})
    b.start()
    yield b
    b.stop()


@pytest.fixture
def nodelay_broker(broker: Broker) -> Broker:
    """The test's broker with ``set_tcp_nodelay true``: without it mosquitto holds the
    ``house/state`` that follows a QoS 0 ``house/clock`` until the service's delayed TCP
    acknowledgement, ~40 ms, a third of a step at the service tests' speeds (SERVICE.md,
    "One step")."""
    broker.stop()
    broker.conf.write_text(broker.conf.read_text() + "set_tcp_nodelay true\n")
    broker.start()
    return broker

