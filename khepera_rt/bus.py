"""The zenoh bus: sessions that stay on this host by default, and the runtime's publisher.

Default set-up (no ``--zenoh-config``): every process is a zenoh *peer* with multicast
scouting off.  ``serve`` listens on ``bus.endpoint`` (``tcp/127.0.0.1:7447``); the monitor
and the checkpoint service connect to that endpoint and listen only on a loopback port of
their own, so a default run opens no socket reachable from another host and sends nothing
beyond loopback.  A peer that starts before ``serve`` keeps retrying the connection, so the
services may be started in any order.  ``--zenoh-config FILE`` (JSON5, the full zenoh
configuration) replaces all of this for other set-ups: a router, other hosts.

Keys (``<id>`` the robot id; payloads are :mod:`khepera_rt.messages` in MessagePack):

* ``khepera/<id>/sensors``, ``khepera/<id>/state`` - every tick;
* ``khepera/<id>/events`` - as they happen;
* ``khepera/<id>/weights`` - every ``runtime.weights_every`` ticks, and on demand: a
  ``get`` on the same key is answered by a queryable with the current snapshot;
* ``khepera/<id>/sim/pose`` - the simulated robot's true pose every ``sim.pose_every``
  ticks; ``khepera/<id>/sim/arena`` - its arena, put once at start and answered on a ``get``
  (:meth:`BusPublisher.serve_arena`); a real robot publishes neither;
* ``khepera/<id>/alive`` - a liveliness token held while serve runs.  One robot id, one
  runtime: before declaring it, serve asks the bus whether the token is already alive
  (:func:`check_robot_id_free`) and refuses to start if it is.

Publishing never blocks the tick: every publisher uses ``CongestionControl.DROP`` (a slow or
stalled subscriber loses samples, the loop loses nothing) and a failing ``put`` is counted,
not raised.  Weights go at a lower priority than the per-tick messages and events.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
import threading
from collections.abc import Callable
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path
from typing import Any, Final, Literal

import msgspec
import zenoh
import zenoh.ext

from khepera_rt import messages
from khepera_rt.config import BusConfig

log = logging.getLogger(__name__)

Role = Literal["serve", "client"]

TOPIC_OF = messages.TOPIC_OF
"""The key expression topic each message is published on (``khepera_rt.messages``)."""


class BusError(RuntimeError):
    """The zenoh session cannot be opened as configured; says which endpoint or file."""


class RobotIdInUse(BusError):
    """Another runtime on the bus holds this robot id's liveliness token."""


ALIVE_CHECK_S = 2.0
"""Longest wait for the bus to say whether a robot id's token is alive, seconds.  The answer
comes from the peers or router the session is connected to; on loopback it takes well under
a millisecond, so the bound matters only for a slow or half-open link."""
ALIVE_SETTLE_S = 0.3
"""How long a peer keeps asking, seconds.  A router knows every token at once, but a peer
learns a token only from its holder, once gossip has connected the two: measured on loopback
through a third peer, a get right after ``open`` missed the token 9 times in 15, and saw it
every time from 5 ms on."""
_ALIVE_POLL_S = 0.05


def alive_settle_s(bus: BusConfig) -> float:
    """How long ``serve`` asks whether its robot id is alive: 0 (one question) when a router
    answers (``mode: "client"``) or when the session reaches nobody at start (serve's default
    layout: it only listens), else :data:`ALIVE_SETTLE_S`."""
    if not bus.zenoh_config:
        return 0.0
    conf = zenoh_config(bus, "serve")

    def get(key: str) -> Any:
        try:
            return json.loads(conf.get_json(key))
        except Exception:  # not set, or not JSON: take the zenoh default
            return None

    if get("mode") == "client":
        return 0.0
    if not get("connect/endpoints") and get("scouting/multicast/enabled") is False:
        return 0.0
    return ALIVE_SETTLE_S


def check_robot_id_free(
    session: zenoh.Session,
    robot_id: str,
    timeout: float = ALIVE_CHECK_S,
    settle_s: float = 0.0,
) -> None:
    """Raise :class:`RobotIdInUse` if ``khepera/<robot_id>/alive`` is alive on the bus.

    Two runtimes with one robot id would interleave their messages and their checkpoints; the
    second to start is refused.  Asked before this session declares its own token: once, or
    every 50 ms for ``settle_s`` seconds (see :data:`ALIVE_SETTLE_S`), all within
    ``settle_s + timeout`` seconds.  A bus that cannot answer (the query fails) is logged and
    not held against the start: it cannot tell either way.
    """
    import time

    key = messages.key(robot_id, "alive")
    start = time.monotonic()
    while True:
        left = settle_s + timeout - (time.monotonic() - start)
        try:
            replies = session.liveliness().get(key, timeout=max(_ALIVE_POLL_S, left))
            alive = [r for r in replies if r.ok is not None]
        except Exception as exc:  # a closing session, a refused query: cannot tell
            log.warning("could not ask the bus whether %s is alive: %s", key, exc)
            return
        if alive:
            raise RobotIdInUse(
                f"robot id {robot_id!r} is already alive on the bus ({key}): another serve "
                "holds it; stop that one first, or give this run its own --robot-id"
            )
        if time.monotonic() - start >= settle_s:
            return
        time.sleep(_ALIVE_POLL_S)


_PRIVATE_KEY_FIELDS: Final = (
    "transport/link/tls/connect_private_key",
    "transport/link/tls/listen_private_key",
)
"""zenoh config fields that name a private key file."""


def check_secrets_private(
    path: Path, conf: zenoh.Config, setting: str = "bus.zenoh_config"
) -> None:
    """Refuse a zenoh config that holds a password, or names a private key, readable by others.

    A password in a client file, or a TLS key, that the group or everyone can read lets any
    local user join the bus as that role; a file copied with ``cp`` gets 0644.  So a secret
    must be 0600 (or stricter) before the runtime or a service will use it.
    """
    secrets: list[tuple[Path, str]] = []
    if re.search(r"\bpassword\b", path.read_text(errors="replace")):
        secrets.append((path, "a password"))
    for field in _PRIVATE_KEY_FIELDS:
        try:
            value = json.loads(conf.get_json(field))
        except Exception:  # absent or not JSON: no key named there
            continue
        if isinstance(value, str) and value and Path(value).is_file():
            secrets.append((Path(value), f"the private key of {field.rsplit('/', 1)[-1]}"))
    for secret, what in secrets:
        mode = secret.stat().st_mode & 0o777
        if mode & 0o077:
            raise BusError(
                f"{setting}: {secret} holds {what} and is readable by others "
                f"(mode {mode:04o}); make it private: chmod 600 {secret}"
            )


def _enable_timestamping(conf: zenoh.Config, what: str) -> None:
    """Timestamp every sample: the events' advanced publisher (its cache for late subscribers,
    :data:`EVENT_HISTORY`) needs it, in every mode."""
    try:
        conf.insert_json5("timestamping/enabled", "true")
    except Exception as exc:  # zenoh raises its own ZError
        raise BusError(f"bus.zenoh_config: {what}: cannot enable timestamping: {exc}") from None


def load_config_file(path: Path, what: str) -> zenoh.Config:
    """A zenoh JSON5 file whose secrets are private; :class:`BusError` naming ``what`` (the
    setting or flag that named it) and the file otherwise."""
    if not path.is_file():
        raise BusError(f"{what}: no such file {path}")
    try:
        conf = zenoh.Config.from_file(str(path))
    except Exception as exc:  # zenoh raises its own ZError for a bad file
        raise BusError(f"{what}: {path}: not a usable zenoh config: {exc}") from None
    check_secrets_private(path, conf, what)
    return conf


def zenoh_config(bus: BusConfig, role: Role = "serve") -> zenoh.Config:
    """The zenoh configuration of ``role``: ``bus.zenoh_config`` if given, else loopback-only.

    ``serve`` listens on ``bus.endpoint``; a ``client`` (monitor, checkpoint service, a
    test's subscriber) connects to it and listens on a free loopback port.
    """
    if bus.zenoh_config:
        path = Path(bus.zenoh_config)
        conf = load_config_file(path, "bus.zenoh_config")
        _enable_timestamping(conf, str(path))
        return conf
    conf = zenoh.Config()
    _enable_timestamping(conf, "the default")
    try:
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        if role == "serve":
            conf.insert_json5("listen/endpoints", json.dumps([bus.endpoint]))
        else:
            conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
            conf.insert_json5("connect/endpoints", json.dumps([bus.endpoint]))
    except Exception as exc:
        raise BusError(f"bus.endpoint: {bus.endpoint!r} is not a zenoh endpoint: {exc}") from None
    return conf


BIND_RETRY_S = 3.0
"""How long ``serve`` retries an endpoint that is still in use, seconds: right after a
``kill -9`` of a previous serve the port can stay taken for a moment."""
_BIND_RETRY_DELAY_S = 0.25
OPEN_NOTICE_S: Final = 3.0
"""After this long inside ``zenoh.open`` a notice says what it waits for: a zenoh client
(``mode: "client"``, ``connect/timeout_ms: -1``) waits for its router for ever, silently."""


def open_session(
    bus: BusConfig, role: Role = "serve", *, retry_in_use_s: float = BIND_RETRY_S
) -> zenoh.Session:
    """Open a zenoh session for ``role`` (see :func:`zenoh_config`); :class:`BusError` if not.

    ``serve`` retries for up to ``retry_in_use_s`` seconds while its listening endpoint is in
    use, saying so once; then it gives up with the endpoint and what to do.
    """
    import time

    where = bus.zenoh_config or bus.endpoint
    deadline = time.monotonic() + retry_in_use_s
    said = False
    while True:
        conf = zenoh_config(bus, role)
        notice = threading.Timer(
            OPEN_NOTICE_S,
            log.warning,
            args=(
                "still opening the zenoh session on %s after %g s: a zenoh client waits until "
                "its router answers (is the router running and reachable?); Ctrl-C stops",
                where,
                OPEN_NOTICE_S,
            ),
        )
        notice.daemon = True
        notice.start()
        try:
            return zenoh.open(conf)
        except Exception as exc:
            in_use = "Address already in use" in str(exc)
            if role == "serve" and in_use and time.monotonic() < deadline:
                if not said:
                    log.warning(
                        "%s is in use (a serve just killed?); retrying for up to %g s",
                        where,
                        retry_in_use_s,
                    )
                    said = True
                time.sleep(_BIND_RETRY_DELAY_S)
                continue
            hint = (
                " (is another serve or a zenoh router already listening there? choose another "
                "with --set bus.endpoint=tcp/127.0.0.1:PORT or --zenoh-config)"
                if role == "serve" and not bus.zenoh_config
                else ""
            )
            raise BusError(f"cannot open the zenoh session on {where}: {exc}{hint}") from None
        finally:
            notice.cancel()


EVENT_HISTORY: Final = 32
"""Events a runtime keeps for subscribers that join late (see :class:`BusPublisher`)."""


def subscribe_events(
    session: zenoh.Session, key: str, callback: Callable[[zenoh.Sample], None]
) -> Any:
    """Subscribe to events on ``key`` (may hold ``*``), with each publisher's recent history:
    the events a runtime published before this subscriber reached it arrive too."""
    return zenoh.ext.declare_advanced_subscriber(
        session,
        key,
        callback,
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=EVENT_HISTORY),
    )


class BusPublisher:
    """The runtime's :class:`~khepera_rt.runtime.Publisher` on a zenoh session.

    Declares one publisher a topic, the liveliness token ``khepera/<id>/alive`` and
    (through :meth:`serve_weights`) the on-demand weights queryable; raises
    :class:`RobotIdInUse` first, declaring nothing, if the token is already alive on the bus.
    """

    enabled = True

    def __init__(
        self, session: zenoh.Session, robot_id: str, *, alive_settle_s: float = 0.0
    ) -> None:
        check_robot_id_free(session, robot_id, settle_s=alive_settle_s)
        self.session = session
        self.robot_id = robot_id
        self.published = 0
        self.failed = 0
        drop = zenoh.CongestionControl.DROP
        self._publishers: dict[type[msgspec.Struct], Any] = {}
        for kind, topic in TOPIC_OF.items():
            priority = (
                zenoh.Priority.DATA_LOW if kind is messages.WeightsSnapshot else zenoh.Priority.DATA
            )
            key = messages.key(robot_id, topic)
            if kind is messages.Event:
                # Events are few and each matters (start, resume, partitions, stop), but the
                # first ones go out before a subscriber's session has (re)connected to a
                # restarted serve.  An advanced publisher keeps the last EVENT_HISTORY in a
                # cache and announces itself, so a late or reconnecting subscriber that asks
                # for history (services.monitor) gets them; plain subscribers see no change.
                try:
                    self._publishers[kind] = zenoh.ext.declare_advanced_publisher(
                        session,
                        key,
                        congestion_control=drop,
                        priority=priority,
                        cache=zenoh.ext.CacheConfig(EVENT_HISTORY),
                        publisher_detection=True,
                    )
                    continue
                except Exception as exc:  # a session opened without timestamping
                    log.warning(
                        "events are published without history for late subscribers: %s", exc
                    )
                self._publishers[kind] = session.declare_publisher(
                    key, congestion_control=drop, priority=priority
                )
            else:
                self._publishers[kind] = session.declare_publisher(
                    key, congestion_control=drop, priority=priority
                )
        self._token = session.liveliness().declare_token(messages.key(robot_id, "alive"))
        self._queryable: Any = None
        self._arena_queryable: Any = None
        self.last_weights: bytes | None = None
        self._closed = False

    def publish(self, message: msgspec.Struct) -> None:
        if self._closed:
            return
        data = messages.encode(message)
        if type(message) is messages.WeightsSnapshot:
            self.last_weights = data
        try:
            self._publishers[type(message)].put(data)
        except Exception as exc:  # a closing session; never let the bus stop a tick
            self.failed += 1
            log.debug("publish failed: %s", exc)
            return
        self.published += 1

    def has_subscribers(self, kind: type[msgspec.Struct]) -> bool:
        """Whether a subscriber on the bus wants ``kind`` (zenoh's matching status of its
        publisher); True when zenoh cannot tell, so nothing is withheld by mistake."""
        try:
            return bool(self._publishers[kind].matching_status.matching)
        except Exception:  # an advanced publisher, or a closing session
            return True

    def serve_weights(self, provider: Callable[[], bytes | None]) -> None:
        """Answer ``get khepera/<id>/weights`` with ``provider()`` (encoded WeightsSnapshot).

        ``provider`` runs on a zenoh thread; see :func:`loop_provider` to take the snapshot
        on the asyncio loop between ticks.
        """
        key = messages.key(self.robot_id, "weights")

        def answer(query: zenoh.Query) -> None:
            try:
                data = provider()
            except Exception as exc:
                query.reply_err(f"no snapshot: {exc}".encode())
                return
            if data is None:
                query.reply_err(b"no snapshot yet")
            else:
                query.reply(key, data)

        self._queryable = self.session.declare_queryable(key, answer)

    def serve_arena(self, arena: messages.SimArena) -> None:
        """Put the simulator's arena once and answer every later ``get`` of
        ``khepera/<id>/sim/arena`` with it, so a subscriber that joins late can draw the map."""
        key = messages.key(self.robot_id, "sim/arena")
        data = messages.encode(arena)

        def answer(query: zenoh.Query) -> None:
            try:
                query.reply(key, data)
            except Exception as exc:  # the querier went away
                log.debug("arena reply failed: %s", exc)

        self._arena_queryable = self.session.declare_queryable(key, answer)
        self.publish(arena)

    def close(self) -> None:
        """Undeclare everything (the liveliness token last: ``alive`` ends with the bus)."""
        if self._closed:
            return
        self._closed = True
        for entity in [
            self._queryable,
            self._arena_queryable,
            *self._publishers.values(),
            self._token,
        ]:
            if entity is None:
                continue
            try:
                entity.undeclare()
            except Exception as exc:
                log.debug("undeclare failed: %s", exc)


def loop_provider(
    loop: asyncio.AbstractEventLoop,
    snapshot: Callable[[], msgspec.Struct],
    fallback: Callable[[], bytes | None],
    timeout: float = 1.0,
) -> Callable[[], bytes | None]:
    """A thread-safe weights provider: takes ``snapshot()`` on ``loop`` (between ticks, so
    the learner is never read mid-update), or returns ``fallback()`` if the loop does not
    answer within ``timeout`` s (it is stopping, or stuck)."""

    def provide() -> bytes | None:
        if threading.current_thread() is threading.main_thread() or loop.is_closed():
            return fallback()

        async def take() -> bytes:
            return messages.encode(snapshot())

        try:
            future = asyncio.run_coroutine_threadsafe(take(), loop)
            return future.result(timeout)
        except (FutureTimeout, RuntimeError):
            return fallback()

    return provide
