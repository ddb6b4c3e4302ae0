"""``khepera-rt monitor``: a live terminal dashboard of every robot on the zenoh bus.

It subscribes to ``khepera/<id>/sensors``, ``state`` and ``events`` (every robot, or
``--robot-id``) and follows the liveliness tokens ``khepera/<id>/alive``, so robots may come and
go; while nothing publishes it shows a "no robot" view.  It knows only the published messages.
``q`` (when stdin is a terminal) or Ctrl-C quits the live dashboard.

``--once`` listens for ``--wait`` seconds, prints one plain-text snapshot and exits (over ssh,
in a script).  ``--record FILE`` writes everything received (``khepera_rt.records``):
``FILE.mcap`` as MCAP, a channel a key with its JSON Schema (Foxglove and the MCAP tools open
it), any other name appended to as JSON Lines, one object a line:
``{"t": <unix time>, "key": "khepera/r1/state", "message": {...}}`` for a message and
``{"t": ..., "key": "khepera/r1/alive", "alive": true}`` for a liveliness change.
``--record-weights`` records the weights snapshots too (large: a few hundred kB each).
An MCAP file gets its footer when the monitor stops on q, Ctrl-C, SIGTERM or SIGHUP.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from khepera_rt import messages, records
from khepera_rt.bus import subscribe_events
from services import _bus
from services.monitor.model import BusModel
from services.monitor.view import render_rich, render_text

if TYPE_CHECKING:
    import zenoh

TOPICS = ("sensors", "state", "events")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``khepera-rt monitor``."""
    parser.add_argument(
        "--once", action="store_true", help="print one plain-text snapshot and exit"
    )
    parser.add_argument(
        "--wait",
        type=float,
        default=2.0,
        metavar="SECONDS",
        help="with --once: how long to listen before printing (default 2.0)",
    )
    parser.add_argument(
        "--record",
        metavar="FILE",
        type=Path,
        help="record every message received: FILE.mcap as MCAP (with the JSON Schemas), "
        "any other name appended to as JSON Lines",
    )
    parser.add_argument(
        "--record-weights",
        action="store_true",
        help="with --record: the weights snapshots too (a few hundred kB each)",
    )
    parser.add_argument(
        "--refresh",
        type=float,
        default=4.0,
        metavar="HZ",
        help="dashboard redraws a second (default 4)",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="SECONDS",
        help="stop the live dashboard after this long (default: until q or Ctrl-C)",
    )
    parser.add_argument(
        "--headless",
        action="store_true",
        help="no dashboard: log robots coming and going, one line each (for a systemd unit "
        "with --record)",
    )
    _bus.add_bus_arguments(parser)


class Monitor:
    """The zenoh side: subscribers and the liveliness subscriber feeding a :class:`BusModel`."""

    def __init__(
        self, model: BusModel, recorder: records.RecordWriter | None, weights: bool = False
    ) -> None:
        self.model = model
        self.recorder = recorder
        self.topics = (*TOPICS, "weights") if weights else TOPICS
        self._handles: list[object] = []
        self.log_liveliness = False

    def attach(self, session: zenoh.Session) -> None:
        who = self.model.robot_id or "*"
        for topic in self.topics:
            key = messages.key(who, topic)
            if topic == "events":
                # with history: a restarted serve's start and resume events go out before
                # this session has reconnected to it
                self._handles.append(subscribe_events(session, key, self._on_sample))
            else:
                self._handles.append(session.declare_subscriber(key, self._on_sample))
        # history=True: tokens that exist already are reported at once, not only new ones.
        self._handles.append(
            session.liveliness().declare_subscriber(
                messages.key(who, "alive"), self._on_alive, history=True
            )
        )

    def detach(self) -> None:
        for handle in reversed(self._handles):
            handle.undeclare()  # type: ignore[attr-defined]
        self._handles.clear()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        stamp = sample.timestamp
        sent_at = stamp.get_time().timestamp() if stamp is not None else None
        msg = self.model.ingest(key, sample.payload.to_bytes(), sent_at=sent_at)
        if msg is not None and self.recorder is not None:
            self.recorder.write_message(key, msg)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        import zenoh

        key = str(sample.key_expr)
        alive = sample.kind == zenoh.SampleKind.PUT
        robot = self.model.liveliness(key, alive)
        if robot is not None and self.log_liveliness:
            print(f"{robot}: {'alive' if alive else 'gone'}", flush=True)
        if robot is not None and self.recorder is not None:
            self.recorder.write_alive(key, alive)


def main(args: argparse.Namespace) -> int:
    """Run the dashboard (or ``--once``)."""
    try:
        bus = _bus.bus_config(args)
    except ValueError as exc:
        print(f"khepera-rt monitor: {exc}", file=sys.stderr)
        return 2
    where = f"zenoh config {bus.zenoh_config}" if bus.zenoh_config else f"via {bus.endpoint}"
    if args.record_weights and not args.record:
        print("khepera-rt monitor: --record-weights needs --record FILE", file=sys.stderr)
        return 2
    try:
        recorder = records.open_writer(args.record) if args.record else None
    except records.RecordExists as exc:
        print(f"khepera-rt monitor: --record: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"khepera-rt monitor: --record {args.record}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    try:
        session = _bus.open_session(bus)
    except RuntimeError as exc:  # khepera_rt.bus.BusError: names the endpoint or file
        if recorder is not None:
            recorder.close()
        print(f"khepera-rt monitor: {exc}", file=sys.stderr)
        return 2
    model = BusModel(args.robot_id)
    monitor = Monitor(model, recorder, weights=args.record_weights)
    stop = threading.Event()
    # SIGTERM (systemd, kill) and SIGHUP (a closed terminal or ssh session) stop it as q and
    # Ctrl-C do, so an MCAP record gets its footer
    _bus.stop_on_signals(stop, signal.SIGTERM, signal.SIGHUP)
    try:
        monitor.attach(session)
        if args.once:
            stop.wait(max(0.0, args.wait))
            sys.stdout.write(render_text(model, where))
        elif args.headless:
            monitor.log_liveliness = True
            print(f"khepera-rt monitor: listening {where}", flush=True)
            stop.wait(args.duration)
        else:
            _live(model, where, stop, args.refresh, args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        monitor.detach()
        session.close()
        if recorder is not None:
            recorder.close()
    return 0


QUIT_KEYS = b"qQ"
"""Keys that quit the live dashboard when stdin is a terminal (Ctrl-C always does)."""


def _live(
    model: BusModel, where: str, stop: threading.Event, hz: float, duration: float | None
) -> None:
    from rich.console import Group
    from rich.live import Live
    from rich.text import Text

    period = 1.0 / max(0.2, hz)
    end = None if duration is None else time.monotonic() + duration
    keys = _Keys.open()
    hint = Text("q or Ctrl-C quits" if keys is not None else "Ctrl-C quits", style="dim")

    def frame() -> Group:
        return Group(render_rich(model, where), hint)

    try:
        with Live(frame(), auto_refresh=False, screen=False) as live:
            while not stop.is_set() and (end is None or time.monotonic() < end):
                live.update(frame(), refresh=True)
                if keys is None:
                    stop.wait(period)
                elif keys.quit_pressed(period):
                    break
    finally:
        if keys is not None:
            keys.close()


class _Keys:
    """Single key presses from a terminal on stdin, for ``q`` to quit the dashboard.

    The terminal is put in cbreak mode (keys arrive one at a time, unechoed, so they do not
    scribble over the dashboard) with signals kept, so Ctrl-C still interrupts; its settings
    are restored on close, whatever ended the dashboard.  Without a terminal on stdin (a
    pipe, /dev/null, a systemd unit) there is nothing to read and the dashboard ignores keys.
    """

    def __init__(self, fd: int, saved: list[Any]) -> None:
        self.fd: int | None = fd
        self._tty = fd
        self._saved = saved

    @classmethod
    def open(cls) -> _Keys | None:
        try:
            fd = sys.stdin.fileno()
        except (AttributeError, OSError, ValueError):  # no stdin, or a test's fake one
            return None
        if not os.isatty(fd):
            return None
        # only in the foreground: a background job that changes its terminal is stopped
        # (SIGTTOU), and the keys belong to the shell anyway; a terminal that is not this
        # process's controlling one (ENOTTY here) has no job control to fear
        try:
            if os.tcgetpgrp(fd) != os.getpgrp():
                return None
        except OSError:
            pass
        import termios
        import tty

        try:
            saved = termios.tcgetattr(fd)
            tty.setcbreak(fd, termios.TCSANOW)
        except termios.error:
            return None
        return cls(fd, saved)

    def quit_pressed(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for keys; True when a quit key was among them."""
        if self.fd is None:
            time.sleep(timeout)
            return False
        ready, _, _ = select.select([self.fd], [], [], timeout)
        if not ready:
            return False
        try:
            data = os.read(self.fd, 64)
        except OSError:
            data = b""
        if not data:  # the terminal went away: stop reading it, keep the dashboard
            self.fd = None
            return False
        return any(k in QUIT_KEYS for k in data)

    def close(self) -> None:
        import termios

        with contextlib.suppress(termios.error, OSError):  # the terminal may be gone
            termios.tcsetattr(self._tty, termios.TCSADRAIN, self._saved)
