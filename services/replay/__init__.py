"""``khepera-rt replay FILE``: publish a record (MCAP or JSON lines) back onto the bus.

The replay stands in for ``serve``: with no flags it listens on ``bus.endpoint``
(``tcp/127.0.0.1:7447``), so ``khepera-rt monitor``, the dashboard and any subscriber connect
to it as they would to a live robot; it holds each replayed robot's liveliness token
``khepera/<id>/alive`` while it runs (refusing, like serve, a robot id already alive on the
bus: ``--robot-id NEW`` renames a single-robot record) and answers ``get
khepera/<id>/weights`` with the last weights snapshot replayed.

It reads the record twice.  First it validates every message (the message Structs that
``schemas/`` are generated from decide, and the key must be the one the message belongs on):
a bad message is named (file and line, or message number) and skipped, so one damaged line
does not cost the rest of a run.  A record cut short (an MCAP file without its footer after
a ``kill -9``) is replayed up to where it stops, with a warning.  Then it waits up to
``--wait`` seconds for a subscriber, and publishes each message on its key, in file order,
with the recorded gaps between them divided by ``--speed`` (``--speed 0`` or ``--fast``: no
waits), a single gap capped at ``--max-gap`` seconds.  Messages go with zenoh's blocking
congestion control at one priority: a replay is no control loop, and what is recorded should
arrive whole and in order.

Shares (``khepera/<id>/share/credit``, learning together) are recorded but never replayed: a
replay shows what a robot did, and live robots with ``share.enabled`` would merge a replayed
share into what they learn (under a renamed id, as a goal they never saw).  Their count is
said, and they are not counted as replayed.

Exit status: 0 everything replayed, 1 some messages skipped or the record cut short (the rest
was replayed), 2 the file cannot be read or the bus cannot be opened, 130 Ctrl-C (clean).
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec

from khepera_rt import messages, records
from services import _bus

if TYPE_CHECKING:
    import zenoh

SHOW_BAD = 10
"""Bad messages named one by one; the rest are counted."""
_POLL_S = 0.05
LINGER_S = 1.0
"""How long the replay keeps its session open after the last message, so that the queued
ones reach their subscribers before it closes, seconds."""
SETTLE_S = 0.2
"""After the first publisher sees a subscriber, how long to let the other publishers' routes
settle before the first message, seconds."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``khepera-rt replay``."""
    parser.add_argument("file", type=Path, metavar="FILE", help="a record: FILE.mcap or JSON lines")
    parser.add_argument(
        "--speed",
        type=_speed,
        default=1.0,
        metavar="X",
        help="X times the recorded pace (default 1; 0: as fast as possible)",
    )
    parser.add_argument("--fast", action="store_true", help="as fast as possible (--speed 0)")
    parser.add_argument(
        "--robot-id",
        type=_bus.robot_id_arg,
        metavar="NEW",
        help="publish a single-robot record as robot NEW (keys and messages)",
    )
    parser.add_argument(
        "--max-gap",
        type=_seconds,
        default=5.0,
        metavar="SECONDS",
        help="longest wait between two messages, at any speed (default 5)",
    )
    parser.add_argument(
        "--wait",
        type=_seconds,
        default=10.0,
        metavar="SECONDS",
        help="wait up to this long for a subscriber before replaying (default 10; 0: none)",
    )
    parser.add_argument(
        "--config", metavar="FILE", help="khepera-rt TOML config; only its [bus] section is used"
    )
    parser.add_argument(
        "--endpoint",
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on, as serve does (default: bus.endpoint, "
        "tcp/127.0.0.1:7447)",
    )
    parser.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="a full zenoh configuration file (JSON5), e.g. deploy/zenoh/*.json5",
    )
    parser.add_argument("-q", "--quiet", action="store_true", help="only errors and warnings")


def _speed(text: str) -> float:
    value = _seconds(text)
    if value > 1e6:
        raise argparse.ArgumentTypeError(f"speed {text} is more than 1e6 (use 0 for no waits)")
    return value


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text} is not a finite number >= 0")
    return value


class Replayed(msgspec.Struct):
    """What a replay did (also what the first pass found)."""

    messages: int = 0
    published: int = 0
    bad: int = 0
    failed: int = 0
    shares: int = 0
    """Shares found and not replayed (see the module docstring)."""
    keys: dict[str, int] = {}
    robots: list[str] = []
    problem: str | None = None


def _err(text: str) -> None:
    print(f"khepera-rt replay: {text}", file=sys.stderr, flush=True)


def validate(path: Path, rename: str | None = None) -> Replayed:
    """The first pass: count the valid messages by key (after ``rename``), name the bad ones."""
    reader = records.RecordReader(path)
    found = Replayed(keys={})
    robots: dict[str, None] = {}
    for entry in reader:
        try:
            msg = records.check(reader, entry)
        except records.BadEntry as exc:
            found.bad += 1
            if found.bad <= SHOW_BAD:
                _err(f"skipping a bad message: {exc}")
            continue
        if isinstance(msg, bool):  # a liveliness change: the replay holds the token itself
            continue
        if isinstance(msg, messages.ShareCredit):  # never taught to live robots
            found.shares += 1
            continue
        robots[msg.robot_id] = None
        found.messages += 1
        key = records.TOPIC_OF_TAG[records.tag_of(msg)]
        full = messages.key(rename or msg.robot_id, key)
        found.keys[full] = found.keys.get(full, 0) + 1
    if found.bad > SHOW_BAD:
        _err(f"... and {found.bad - SHOW_BAD} more bad messages")
    found.robots = list(robots)
    found.problem = reader.problem
    return found


def _messages(path: Path, rename: str | None) -> Iterator[tuple[int, messages.AnyMessage]]:
    """(receive time ns, message) of every valid message, renamed, in file order."""
    reader = records.RecordReader(path)
    for entry in reader:
        try:
            msg = records.check(reader, entry)
        except records.BadEntry:
            continue  # named by the first pass
        if isinstance(msg, bool | messages.ShareCredit):
            continue
        if rename is not None:
            msg = msgspec.structs.replace(msg, robot_id=rename)
        yield entry.t_ns, msg


class Replayer:
    """Publishers a key, liveliness tokens, the weights queryables; on one zenoh session."""

    def __init__(self, session: zenoh.Session, robots: list[str], keys: list[str]) -> None:
        import zenoh

        from khepera_rt import bus as _kbus

        self.session = session
        self._entities: list[Any] = []
        for robot in robots:  # refuses a robot id alive on the bus, before declaring anything
            _kbus.check_robot_id_free(session, robot)
        self.publishers: dict[str, Any] = {}
        for key in keys:
            self.publishers[key] = session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.DATA
            )
        self._last_weights: dict[str, bytes] = {}
        for robot in robots:
            wkey = messages.key(robot, "weights")
            if wkey in self.publishers:
                self._entities.append(session.declare_queryable(wkey, self._answer(wkey)))
            self._entities.append(
                session.liveliness().declare_token(messages.key(robot, "alive"))
            )

    def _answer(self, key: str) -> Any:
        def answer(query: zenoh.Query) -> None:
            data = self._last_weights.get(key)
            if data is None:
                query.reply_err(b"no weights replayed yet")
            else:
                query.reply(key, data)

        return answer

    def matched(self) -> bool:
        """Some subscriber on the bus wants one of the keys."""
        for pub in self.publishers.values():
            try:
                if pub.matching_status.matching:
                    return True
            except Exception:  # an older zenoh without matching status: cannot tell
                return True
        return False

    def publish(self, key: str, data: bytes) -> bool:
        if key.endswith("/weights"):
            self._last_weights[key] = data
        try:
            self.publishers[key].put(data)
        except Exception:
            return False
        return True

    def close(self) -> None:
        for entity in [*self.publishers.values(), *self._entities]:
            with contextlib.suppress(Exception):  # a closing session
                entity.undeclare()
        self.publishers.clear()
        self._entities.clear()


def replay(
    path: Path,
    replayer: Replayer,
    stop: threading.Event,
    speed: float,
    max_gap: float,
    rename: str | None = None,
) -> Replayed:
    """Publish every valid message of ``path`` at ``speed`` (0: no waits) until ``stop``."""
    done = Replayed(keys={})
    start = time.monotonic()
    due = 0.0  # seconds after start the next message is due
    previous: int | None = None
    max_gap_ns = int(max_gap * 1e9)
    for t_ns, msg in _messages(path, rename):
        if stop.is_set():
            break
        if speed > 0 and previous is not None:
            gap = min(max(0, t_ns - previous), max_gap_ns)  # a clock step back: no wait
            due += gap / 1e9 / speed
            left = start + due - time.monotonic()
            if left > 0 and stop.wait(left):
                break
        previous = t_ns
        key = messages.key(msg.robot_id, records.TOPIC_OF_TAG[records.tag_of(msg)])
        done.messages += 1
        if replayer.publish(key, messages.encode(msg)):
            done.published += 1
        else:
            done.failed += 1
    return done


def main(args: argparse.Namespace) -> int:
    """Replay a record; see the module docstring for the exit status."""
    path: Path = args.file
    speed = 0.0 if args.fast else args.speed
    try:
        bus = _bus.bus_config(args)
    except ValueError as exc:
        _err(str(exc))
        return 2
    try:
        found = validate(path, args.robot_id)
    except records.RecordError as exc:
        _err(str(exc))
        return 2
    if found.problem is not None:
        _err(f"warning: {found.problem}")
    if found.messages == 0:
        _err(f"{path}: no valid message to replay")
        return 2
    if args.robot_id is not None and len(found.robots) > 1:
        _err(
            f"{path} holds robots {', '.join(found.robots)}; --robot-id renames a single-robot "
            "record only"
        )
        return 2
    robots = [args.robot_id] if args.robot_id else found.robots
    stop = threading.Event()
    # Ctrl-C, SIGTERM and SIGHUP all end the replay between two messages, cleanly
    _bus.stop_on_signals(stop, signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    from khepera_rt import bus as _kbus

    try:
        session = _kbus.open_session(bus, role="serve", retry_in_use_s=0.0)
    except _kbus.BusError as exc:
        _err(str(exc))
        return 2
    replayer: Replayer | None = None
    done = Replayed()
    interrupted = False
    try:
        try:
            replayer = Replayer(session, robots, list(found.keys))
        except _kbus.RobotIdInUse as exc:
            _err(f"{exc} (or replay this record with --robot-id NEW)")
            return 2
        where = bus.zenoh_config or bus.endpoint
        if not args.quiet:
            pace = "as fast as possible" if speed == 0 else f"at {speed:g}x"
            print(
                f"khepera-rt replay: {found.messages} messages of {', '.join(robots)} from "
                f"{path}, {pace}, on {where}",
                flush=True,
            )
        if args.wait > 0 and not _wait_for_subscriber(replayer, stop, args.wait, args.quiet):
            _err(f"no subscriber after {args.wait:g} s; replaying anyway")
        t0 = time.monotonic()
        done = replay(path, replayer, stop, speed, args.max_gap, args.robot_id)
        if done.published:
            # zenoh has no flush: put() returns once a message is queued, and closing the
            # session may cut what is still queued (a burst of weights snapshots under load)
            stop.wait(LINGER_S)
        if not args.quiet:
            print(
                f"khepera-rt replay: published {done.published} of {found.messages} messages "
                f"in {time.monotonic() - t0:.1f} s",
                flush=True,
            )
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if replayer is not None:
            replayer.close()
        session.close()
    if interrupted or stop.is_set():
        _err(f"stopped after {done.published} of {found.messages} messages")
        return 130
    if found.shares:
        _err(f"not replayed: {found.shares} share message(s) (a replay must not teach live "
             "robots that share what they learn)")  # fmt: skip
    if found.bad:
        _err(f"skipped {found.bad} bad message{'s' if found.bad != 1 else ''}")
    if done.failed:
        _err(f"{done.failed} messages could not be published")
    return 1 if (found.bad or found.problem or done.failed) else 0


def _wait_for_subscriber(
    replayer: Replayer, stop: threading.Event, seconds: float, quiet: bool
) -> bool:
    deadline = time.monotonic() + seconds
    said = False
    while not replayer.matched():
        if stop.is_set() or time.monotonic() >= deadline:
            return False
        if not said and not quiet:
            print(f"khepera-rt replay: waiting up to {seconds:g} s for a subscriber", flush=True)
            said = True
        stop.wait(_POLL_S)
    stop.wait(SETTLE_S)
    return True
