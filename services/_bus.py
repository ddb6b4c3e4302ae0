"""What the services share: the bus arguments, opening a zenoh session as a client, and
stopping on a signal.

A service knows only the published messages (``khepera_rt.messages``) and the bus session
helper; ``--config`` reads the same TOML file as ``serve`` for its ``[bus]`` section, so one
file configures the three processes of a robot host.
"""

from __future__ import annotations

import argparse
import re
import signal
import threading
from typing import TYPE_CHECKING, Any

from khepera_rt import config as _config

if TYPE_CHECKING:
    import zenoh

_ROBOT_ID = re.compile(r"^[A-Za-z0-9_-]+$")


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """``--config``, ``--endpoint``, ``--zenoh-config`` and ``--robot-id``."""
    parser.add_argument(
        "--config", metavar="FILE", help="khepera-rt TOML config; only its [bus] section is used"
    )
    parser.add_argument(
        "--endpoint",
        metavar="ENDPOINT",
        help="zenoh endpoint of serve to connect to (default: bus.endpoint, tcp/127.0.0.1:7447)",
    )
    parser.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="a full zenoh configuration file (JSON5), e.g. deploy/zenoh/*.json5",
    )
    parser.add_argument(
        "--robot-id",
        metavar="ID",
        type=robot_id_arg,
        help="only this robot (default: every robot on the bus)",
    )


def robot_id_arg(text: str) -> str:
    if not _ROBOT_ID.match(text):
        raise argparse.ArgumentTypeError(f"robot id {text!r} is not [A-Za-z0-9_-]+")
    return text


def bus_config(args: argparse.Namespace) -> _config.BusConfig:
    """The ``[bus]`` section of ``--config`` with ``--endpoint``/``--zenoh-config`` on top."""
    bus = _config.load(args.config).bus
    overrides: dict[str, object] = {}
    if args.endpoint:
        overrides["endpoint"] = args.endpoint
    if args.zenoh_config:
        overrides["zenoh_config"] = args.zenoh_config
    if overrides:
        bus = _config.from_mapping(
            {"bus": {**_config_to_dict(bus), **overrides}}, "command line"
        ).bus
    return bus


def _config_to_dict(bus: _config.BusConfig) -> dict[str, object]:
    import msgspec

    return dict(msgspec.structs.asdict(bus))


def open_session(bus: _config.BusConfig) -> zenoh.Session:
    """A zenoh session that connects to serve (or follows ``bus.zenoh_config``).

    Raises ``khepera_rt.bus.BusError`` naming the endpoint or file when it cannot open.
    """
    from khepera_rt import bus as _bus

    return _bus.open_session(bus, role="client")


def stop_on_signals(stop: threading.Event, *signals: int) -> None:
    """Make each of ``signals`` set ``stop``.

    The handler hands ``stop.set()`` to a short thread of its own instead of calling it. A
    handler runs in the main thread between two bytecodes, so it can run while that thread
    holds ``stop``'s own lock inside ``stop.wait()``. ``Event.set()`` would then wait for
    that lock for ever (it is not reentrant), and the signal would hang the service instead
    of stopping it.
    """

    def handler(signum: int, frame: Any) -> None:
        threading.Thread(target=stop.set, name=f"signal-{signum}", daemon=True).start()

    for sig in signals:
        signal.signal(sig, handler)
