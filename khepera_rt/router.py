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
        "--robots",
        metavar="ID,ID,...",
        help="with --print-config: write the secured router of --zenoh-config for these robots "
        "(its one robot's access-control rules, subject and policy copied for each)",
    )
    parser.add_argument(
        "--print-config",
        action="store_true",
        help="print the router configuration (with --robots: the fleet's) and exit",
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

    from khepera_rt.bus import BusError, load_config_file

    if path is None:
        conf = zenoh.Config.from_json5(json.dumps(DEFAULT_CONFIG))
    else:
        file = Path(path)
        try:
            conf = load_config_file(file, "--zenoh-config")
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


def fleet_access_control(conf: Any, robots: list[str]) -> dict[str, Any]:
    """The access control of a secured router ``conf`` written for one robot (its one
    ``runtime-<id>`` subject), with that robot's rules, subject and policy copied for each of
    ``robots``: each runtime may put, declare and answer only under its own
    ``khepera/<id>/**`` and never answer its checkpoint; the services' rules are unchanged."""
    from khepera_rt.messages import ROBOT_ID

    bad = [r for r in robots if not ROBOT_ID.match(r)]
    if bad or not robots or len(set(robots)) != len(robots):
        raise RouterError(
            f"--robots: {', '.join(bad) or ','.join(robots) or 'nothing'}: give distinct robot "
            "ids (letters, digits, '_' and '-'), comma-separated"
        )
    try:
        acl = json.loads(conf.get_json("access_control"))
    except Exception:
        acl = None
    runtimes = [
        s for s in (acl or {}).get("subjects") or [] if str(s.get("id", "")).startswith("runtime-")
    ]
    if not acl or not acl.get("enabled") or len(runtimes) != 1:
        raise RouterError(
            "--robots: --zenoh-config must be a secured router with access control for exactly "
            "one robot (a runtime-<id> subject), as deploy/zenoh/secure/router.json5"
        )
    template = runtimes[0]
    old = template["usernames"][0]

    def mine(rule: dict[str, Any]) -> bool:
        return any(f"khepera/{old}/" in k for k in rule.get("key_exprs", []))

    def rename(text: str, robot: str, suffix: bool) -> str:
        return text.replace(old, robot) if old in text else f"{text}-{robot}" if suffix else text

    per_robot = {r["id"] for r in acl["rules"] if mine(r)}
    rules = [r for r in acl["rules"] if r["id"] not in per_robot]
    subjects = [s for s in acl["subjects"] if s is not template]
    policies = [p for p in acl["policies"] if template["id"] not in p["subjects"]]
    policy = next(p for p in acl["policies"] if template["id"] in p["subjects"])
    for robot in robots:
        for rule in acl["rules"]:
            if rule["id"] in per_robot:
                copy = json.loads(json.dumps(rule).replace(f"khepera/{old}/", f"khepera/{robot}/"))
                copy["id"] = rename(rule["id"], robot, True)
                rules.append(copy)
        subjects.append(
            {**template, "id": rename(template["id"], robot, True),
             "cert_common_names": [robot], "usernames": [robot]}
        )  # fmt: skip
        policies.append(
            {**policy, "id": rename(policy["id"], robot, True),
             "rules": [rename(r, robot, True) if r in per_robot else r for r in policy["rules"]],
             "subjects": [rename(template["id"], robot, True)]}
        )  # fmt: skip
    return {**acl, "rules": rules, "subjects": subjects, "policies": policies}


def _without_nulls(value: Any) -> Any:
    """``value`` without the unset (null) fields zenoh fills in when it reads a config."""
    if isinstance(value, dict):
        return {k: _without_nulls(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_without_nulls(v) for v in value]
    return value


def print_config(path: str, robots: list[str] | None) -> str:
    """The router file ``path`` as text, its ``access_control`` block (the last of the file,
    as shipped) rewritten for ``robots`` when given."""
    text = Path(path).read_text(encoding="utf-8")
    if not robots:
        return text
    import zenoh

    try:
        conf = zenoh.Config.from_file(path)
    except Exception as exc:  # zenoh raises its own ZError for a bad file
        raise RouterError(f"--zenoh-config: {path}: not a usable zenoh config: {exc}") from None
    acl = fleet_access_control(conf, robots)
    start = text.find("\n  access_control:")
    end = text.rstrip().rfind("}")
    if start < 0 or end < start:
        raise RouterError(f"--print-config: {path} has no top-level access_control block last")
    body = json.dumps(_without_nulls(acl), indent=2).replace("\n", "\n  ")
    return (
        f"{text[:start]}\n  // access control for robots {', '.join(robots)}: written by "
        f"khepera-rt router --robots\n  access_control: {body},\n}}\n"
    )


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
        if args.robots and not (args.print_config and args.zenoh_config):
            raise RouterError("--robots: only with --print-config and a secured --zenoh-config")
        if args.print_config:
            if args.zenoh_config is None:
                print(json.dumps(DEFAULT_CONFIG, indent=2))
                return 0
            if not Path(args.zenoh_config).is_file():
                raise RouterError(f"--zenoh-config: no such file {args.zenoh_config}")
            robots = args.robots.split(",") if args.robots else None
            text = print_config(args.zenoh_config, robots)
            zenoh.Config.from_json5(text)  # what it prints, zenoh takes
            sys.stdout.write(text)
            return 0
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
