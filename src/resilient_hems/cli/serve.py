"""``hems serve`` and ``hems house``: the controller as a live service over MQTT, and the
scenario's simulated house as its own process to run it against (SERVICE.md).

A mistake the user can make (a bad broker URL or house id, no broker there, no house
clock, a state folder holding another scenario's log) is one line with exit code 2, never
a traceback. SIGINT and SIGTERM end either cleanly: availability ``offline``, and the
service writes its metrics, exit code 0."""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer

from resilient_hems.cli.common import (
    ConfigOpt,
    UserError,
    note,
    note_overrides,
    out_console,
    user_errors,
)
from resilient_hems.config import load_config

app = typer.Typer(add_completion=False)

BrokerOpt = Annotated[str, typer.Option(
    help="the MQTT broker: mqtt://host[:port], with user:password@ before the host if it "
         "asks, or mqtts://... (TLS)")]
HouseIdOpt = Annotated[str, typer.Option(
    help="the house's id in the topics, hems/<id>/... (letters, digits, _ and -)")]


@contextmanager
def service_errors() -> Iterator[None]:
    """``user_errors``, and the service's own: what a user can fix is one line, exit 2."""
    from resilient_hems.service.house_state import HouseStateError
    from resilient_hems.service.log import ServiceLogError
    from resilient_hems.service.mqtt import MqttError
    from resilient_hems.service.serve import ServiceError

    with user_errors():
        try:
            yield
        except (ServiceError, ServiceLogError, HouseStateError, MqttError,
                TimeoutError) as err:
            raise UserError(" ".join(str(err).split())) from None


def checked_link_options(broker: str, house_id: str) -> None:
    """The broker URL and the house id, checked before anything is built."""
    from resilient_hems.service.codec import Topics
    from resilient_hems.service.mqtt import parse_broker_url

    try:
        parse_broker_url(broker)
        Topics(house_id)
    except ValueError as err:
        raise UserError(str(err)) from None


def positive_speed(speed: float | None) -> None:
    if speed is not None and not speed > 0:
        raise UserError(f"--speed {speed:g}: the simulated seconds per wall second are > 0")


@contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event set by SIGINT or SIGTERM (the handlers restored after)."""
    stop = threading.Event()
    before = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT,
                                                                     signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)


PAHO_CLOSE_NOISE = "Client is not connected"
"""What paho 2.2 logs as an error when its network thread ends after a clean disconnect."""


def _logging() -> None:
    """Warnings and errors on stderr, one line each; not paho's on a clean close."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(name)s: %(message)s")
    logging.getLogger("resilient_hems.service.mqtt.paho").addFilter(
        lambda record: not record.getMessage().startswith(PAHO_CLOSE_NOISE))


@app.command("house")
def house(
    broker: BrokerOpt,
    config: ConfigOpt = None,
    speed: Annotated[float, typer.Option(
        help="simulated seconds per wall second (> 0)")] = 1.0,
    house_id: HouseIdOpt = "house",
    days: Annotated[float | None, typer.Option(
        help="days to run (default: the scenario's simulation.days)")] = None,
    command_wait_s: Annotated[float | None, typer.Option(
        min=0.0, help="longest wait for a step's command [wall s] (default: half a step)")
    ] = None,
    state: Annotated[Path | None, typer.Option(
        help="keep the house's state here after each step, and go on from it when started "
             "again (default: none kept; a restarted house starts from the scenario's "
             "start)")] = None,
) -> None:
    """Run the scenario's simulated house over MQTT: its sensors out, commands and its grid
    switch (hems/<id>/house/grid/set) in."""
    from resilient_hems.service.house import run_house
    from resilient_hems.studies.scenario import with_options

    _logging()
    with service_errors():
        positive_speed(speed)
        checked_link_options(broker, house_id)
        options = [] if days is None else [("the command line", {"simulation": {"days": days}})]
        cfg = with_options(load_config(config), options)
        with stop_on_signals() as stop:
            run = run_house(cfg, broker, speed=speed, house_id=house_id,
                            command_wait_s=command_wait_s, stop=stop, state_dir=state)
        resumed = "" if run.resumed_after is None else (
            f"resumed after the step at {run.resumed_after.isoformat()}; ")
        out_console.print(f"house: {resumed}ran {run.steps} steps, {run.own_rule_steps} of "
                          "them under its own rule" + (" (stopped)" if stop.is_set() else ""))


@app.command("serve")
def serve(
    broker: BrokerOpt,
    config: ConfigOpt = None,
    speed: Annotated[float | None, typer.Option(
        help="the house's speed (> 0), checked against its clock (default: the house's)")
    ] = None,
    http: Annotated[int | None, typer.Option(
        min=0, max=65535, help="serve the status page on this port (0: a free one)")] = None,
    http_host: Annotated[str, typer.Option(
        help="the address the status page listens on: this machine only by default; "
             "0.0.0.0 (or ::) is every interface, so anyone on the network can read the "
             "page (read-only)")] = "127.0.0.1",
    state: Annotated[Path, typer.Option(help="the service's state folder (its log)")] = Path(
        "state"),
    stop_after_steps: Annotated[int | None, typer.Option(
        min=0, help="end once the log holds this many steps, ran or missed (default: the "
                    "scenario's)")] = None,
    house_id: HouseIdOpt = "house",
    controller: Annotated[str, typer.Option(help="a controller variant (hems simulate "
                                                 "--help lists them)")] = "mpc",
) -> None:
    """Run the controller as a live service over MQTT (normal mode while the grid is up,
    the MPC under a storm watch, hems/<id>/storm_watch, and in an outage), logging to
    --state."""
    from resilient_hems.control.factory import variant
    from resilient_hems.service.serve import serve as run
    from resilient_hems.studies.scenario import resolve_scenario

    _logging()
    with service_errors():
        try:
            variant(controller)
        except ValueError as err:
            raise UserError(f"--controller: {err}") from None
        positive_speed(speed)
        checked_link_options(broker, house_id)
        loaded = load_config(config)
        note_overrides(loaded, [controller])
        scenario = resolve_scenario(loaded, controller)
        with stop_on_signals() as stop:
            result = run(scenario, broker, state, speed=speed, house_id=house_id,
                         stop_after_steps=stop_after_steps, http_port=http,
                         http_host=http_host, stop=stop, notes=note)
        if result.note:
            note(result.note)
        out_console.print(
            f"serve: the log holds {result.steps} steps ({result.missed} missed)"
            + (", stopped by a signal" if result.stopped_by else "")
            + f"; wrote {result.metrics_path}")
