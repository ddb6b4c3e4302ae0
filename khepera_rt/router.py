"""``khepera-rt router``: the zenoh router that robots, services and dashboards join as clients.

Without flags it is ``deploy/zenoh/router.json5``: a router listening on
``tcp/127.0.0.1:7447`` with multicast scouting off (no access control, so loopback only).
``--zenoh-config FILE`` takes another router file (``deploy/zenoh/secure/router.json5`` for
TLS, passwords and access control); ``--listen ENDPOINT`` replaces its listen endpoints.
``--zenohd`` runs zenoh's own ``zenohd`` with the same file instead, where it is installed.

Clients join with ``--zenoh-config`` naming a client file (``deploy/zenoh/router-client.json5``:
``mode: "client"``, the router's address, ``timeout_ms: -1``).  A client whose router goes
away keeps running and reconnects when it is back: serve's tick never waits for the bus
(drop congestion control), and its publishers, subscribers and liveliness token are declared
again by zenoh on the new connection (``tests/test_router.py``, ``bench_fleet.py --outage``).

It prints ``router ready on <endpoints>`` once it listens, and runs until SIGINT, SIGTERM or
SIGHUP.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sys
from pathlib import Path
from typing import Any

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

DEFAULT_CONFIG: dict[str, Any] = {
    "mode": "router",
    "listen": {"endpoints": [DEFAULT_ENDPOINT]},
    "scouting": {"multicast": {"enabled": False}},
}
"""The router of ``deploy/zenoh/router.json5`` (a test holds the two equal), built in so an
installed package needs no file from the repository."""


def client_config(endpoint: str) -> dict[str, Any]:
    """A client of the router at ``endpoint``: ``deploy/zenoh/router-client.json5`` with that
    address (a test holds the two equal).  It keeps retrying while the router is away."""
    return {
        "mode": "client",
        "connect": {
            "endpoints": [endpoint],
            "timeout_ms": -1,
            "exit_on_failure": False,
            "retry": {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2},
        },
        "scouting": {"multicast": {"enabled": False}},
    }


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class RouterError(RuntimeError):
    """The router cannot be started as asked; says which file, endpoint or flag."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``khepera-rt router``."""
    parser.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help='a zenoh router configuration (JSON5, mode "router"); default: the built-in '
        "equal of deploy/zenoh/router.json5 (loopback, no multicast)",
    )
    parser.add_argument(
        "--listen",
        metavar="ENDPOINT",
        action="append",
        help="listen here instead of the file's endpoints (repeatable; default "
        f"{DEFAULT_ENDPOINT})",
    )
    parser.add_argument(
        "--zenohd",
        action="store_true",
        help="run zenoh's zenohd (on PATH) with the same configuration instead of zenoh-python",
    )


def router_config(path: str | None, listen: list[str] | None) -> Any:
    """The router's ``zenoh.Config``: ``path`` (or the built-in default), ``listen`` on top;
    :class:`RouterError` for a missing or unusable file or a mode other than router."""
    import zenoh

    from khepera_rt.bus import BusError, check_secrets_private

    if path is None:
        conf = zenoh.Config.from_json5(json.dumps(DEFAULT_CONFIG))
    else:
        file = Path(path)
        if not file.is_file():
            raise RouterError(f"--zenoh-config: no such file {file}")
        try:
            conf = zenoh.Config.from_file(str(file))
        except Exception as exc:  # zenoh raises its own ZError for a bad file
            raise RouterError(f"--zenoh-config: {file}: not a usable zenoh config: {exc}") from None
        try:
            check_secrets_private(file, conf)
        except BusError as exc:
            raise RouterError(str(exc)) from None
        try:
            mode = json.loads(conf.get_json("mode"))
        except Exception:  # not set: zenoh's default mode is peer
            mode = "peer"
        if mode != "router":
            raise RouterError(
                f'--zenoh-config: {file} sets mode {mode!r}, not "router" '
                "(a client file such as router-client.json5 is for serve and the services)"
            )
    if listen:
        try:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        except Exception as exc:
            raise RouterError(f"--listen: {listen} is not a zenoh endpoint list: {exc}") from None
    return conf


def listen_endpoints(conf: Any) -> list[str]:
    """The endpoints a router configuration listens on, as written."""
    try:
        value = json.loads(conf.get_json("listen/endpoints"))
    except Exception:
        return []
    if isinstance(value, dict):  # per-mode form: {router: [...], peer: [...]}
        value = value.get("router", [])
    return [str(v) for v in value] if isinstance(value, list) else []


def _exec_zenohd(conf: Any, args: argparse.Namespace) -> int:
    zenohd = shutil.which("zenohd")
    if zenohd is None:
        raise RouterError(
            "--zenohd: zenohd is not on PATH (install zenoh's router, or drop --zenohd to "
            "run the router in zenoh-python)"
        )
    argv = [zenohd, "-c", args.zenoh_config] if args.zenoh_config else [zenohd]
    if not args.zenoh_config:
        argv += ["--no-multicast-scouting"]
    for endpoint in args.listen or ([] if args.zenoh_config else listen_endpoints(conf)):
        argv += ["-l", endpoint]
    sys.stdout.flush()
    os.execv(zenohd, argv)
    return 0  # not reached


def main(args: argparse.Namespace) -> int:
    """``khepera-rt router``."""
    import zenoh

    try:
        conf = router_config(args.zenoh_config, args.listen)
        if args.zenohd:
            return _exec_zenohd(conf, args)
        endpoints = listen_endpoints(conf)
        # blocked before zenoh starts its threads (they inherit the mask), so every stop
        # signal reaches the sigwait below and none a zenoh thread
        signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        try:
            session = zenoh.open(conf)
        except Exception as exc:
            raise RouterError(
                f"cannot open the zenoh router on {', '.join(endpoints) or 'its endpoints'}: "
                f"{exc} (is another router or a serve already listening there? choose another "
                "with --listen tcp/127.0.0.1:PORT)"
            ) from None
    except RouterError as exc:
        print(f"khepera-rt router: {exc}", file=sys.stderr)
        return 2
    try:
        print(f"router ready on {', '.join(endpoints)} (zid {session.zid()})", flush=True)
        got = signal.sigwait(STOP_SIGNALS)
    finally:
        session.close()
    print(f"router stopped ({signal.Signals(got).name})", flush=True)
    return 0
