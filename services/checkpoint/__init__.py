"""``khepera-rt checkpoint``: store every robot's learner snapshots, serve the newest on request.

The service subscribes to ``khepera/<id>/weights`` (every robot, or ``--robot-id``), writes each
snapshot it keeps as a crash-safe checkpoint file in ``--dir`` (see :mod:`khepera_rt.checkpoint`)
keeping the ``--keep`` newest per robot, and answers the zenoh query
``khepera/<id>/checkpoint/latest`` with the newest good checkpoint on disk, so a runtime on
another host can ``serve --resume zenoh``.  It reads only published messages: a snapshot that
fails validation (:func:`khepera_rt.checkpoint.validate_snapshot`: shapes, and every counter
and weight within what a run can produce), or whose robot id is not the one in the key it
arrived on, is logged and not stored.

``khepera-rt checkpoint --verify DIR`` checks a folder instead (after a crash, say): it prints
every file as good or rejected with the reason, and the checkpoint each robot would resume from.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import signal
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import msgspec

from khepera_rt import checkpoint as ck
from khepera_rt import messages
from services import _bus

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger("khepera-rt.checkpoint")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``khepera-rt checkpoint``."""
    parser.add_argument("--dir", metavar="DIR", type=Path, help="checkpoint folder to write")
    parser.add_argument(
        "--keep",
        type=int,
        default=5,
        metavar="K",
        help="checkpoints kept per robot; older ones are pruned after a new one is durable "
        "(default 5)",
    )
    parser.add_argument(
        "--every",
        type=int,
        default=0,
        metavar="STEPS",
        help="store a snapshot only if at least STEPS ticks after the last stored one "
        "(default 0: every snapshot serve publishes)",
    )
    parser.add_argument(
        "--verify",
        "--list",
        dest="verify",
        metavar="DIR",
        type=Path,
        help="check every checkpoint in DIR, print good/rejected and why, and exit "
        "(exit status 1 if any file is rejected, 2 if a robot has no good one)",
    )
    _bus.add_bus_arguments(parser)


def main(args: argparse.Namespace) -> int:
    """Run the service, or ``--verify`` a folder."""
    if args.verify is not None:
        return verify(args.verify, args.robot_id, sys.stdout)
    if args.dir is None:
        print("khepera-rt checkpoint: give --dir DIR (or --verify DIR)", file=sys.stderr)
        return 2
    if args.keep < 1:
        print(f"khepera-rt checkpoint: --keep must be at least 1, got {args.keep}", file=sys.stderr)
        return 2
    if args.every < 0:
        print(f"khepera-rt checkpoint: --every must be >= 0, got {args.every}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s", stream=sys.stderr)
    try:
        bus = _bus.bus_config(args)
    except ValueError as exc:
        print(f"khepera-rt checkpoint: {exc}", file=sys.stderr)
        return 2
    problem = _unusable_folder(args.dir)
    if problem:
        print(f"khepera-rt checkpoint: --dir {args.dir}: {problem}", file=sys.stderr)
        return 2
    service = CheckpointService(args.dir, keep=args.keep, every=args.every, robot_id=args.robot_id)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = _bus.open_session(bus)
    except RuntimeError as exc:  # khepera_rt.bus.BusError: names the endpoint or file
        print(f"khepera-rt checkpoint: {exc}", file=sys.stderr)
        return 2
    try:
        service.run(session, stop)
    finally:
        session.close()
    return 0


def _unusable_folder(directory: Path) -> str:
    """Why ``directory`` cannot hold checkpoints ("" if it can): made if missing, then a file
    is created and removed in it, so a read-only or full folder is named at start, not at
    the first snapshot."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        return "exists and is not a folder"
    except OSError as exc:
        return f"cannot make the folder: {exc.strerror or exc}"
    probe = directory / f".write-test-{os.getpid()}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.close(fd)
        probe.unlink()
    except OSError as exc:
        return f"cannot write in the folder: {exc.strerror or exc}"
    return ""


class CheckpointService:
    """Subscriber of weights snapshots and queryable of the newest checkpoint per robot."""

    def __init__(self, directory: Path, keep: int, every: int, robot_id: str | None) -> None:
        self.directory = directory
        self.keep = keep
        self.every = every
        self.robot_id = robot_id
        self._inbox: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=64)  # (key, payload)
        self._last_stored: dict[str, tuple[int, str]] = {}  # robot -> (step, run_id)
        self._lock = threading.Lock()  # one writer or reader of the folder at a time

    def run(self, session: zenoh.Session, stop: threading.Event) -> None:
        """Serve until ``stop`` is set: the zenoh callbacks enqueue, this thread writes."""
        self.directory.mkdir(parents=True, exist_ok=True)
        self._report_folder()
        who = self.robot_id or "*"
        sub = session.declare_subscriber(messages.key(who, "weights"), self._on_sample)
        qbl = session.declare_queryable(ck.latest_key(who), self._on_query)
        log.info(
            "storing khepera/%s/weights in %s, keeping %d per robot", who, self.directory, self.keep
        )
        print("ready", flush=True)  # tests and humans: the subscriber is declared
        try:
            while not stop.is_set():
                try:
                    key, payload = self._inbox.get(timeout=0.2)
                except queue.Empty:
                    continue
                self.store(payload, key)
        finally:
            # Drain what already arrived: a snapshot received is a snapshot kept.
            while True:
                try:
                    key, payload = self._inbox.get_nowait()
                except queue.Empty:
                    break
                self.store(payload, key)
            qbl.undeclare()
            sub.undeclare()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()
        try:
            self._inbox.put((str(sample.key_expr), data), timeout=5.0)
        except queue.Full:
            log.error("%s: writer is behind, snapshot dropped", sample.key_expr)

    def store(self, payload: bytes, key: str) -> Path | None:
        """Validate and write one snapshot published on ``key``; returns the file, or None if
        not kept.

        The robot is the one the key names: a payload claiming another robot is refused, or
        anyone allowed to publish on one robot's key could overwrite another's checkpoints."""
        try:
            snap = messages.decode_as(payload, messages.WeightsSnapshot)
        except msgspec.DecodeError as exc:
            log.error("%s: ignored a weights message that does not decode: %s", key, exc)
            return None
        keyed = _robot_of_key(key)
        if snap.robot_id != keyed:
            log.error(
                "%s: refused a snapshot of robot %r (step %d): not the robot %r of its key",
                key,
                snap.robot_id,
                snap.step,
                keyed,
            )
            return None
        if self.robot_id is not None and snap.robot_id != self.robot_id:
            return None
        last = self._last_stored.get(snap.robot_id)
        if last is not None:
            if last == (snap.step, snap.run_id):
                return None  # the same snapshot again (e.g. published on demand)
            if self.every and last[1] == snap.run_id and snap.step < last[0] + self.every:
                return None
        try:
            with self._lock:
                path = ck.write_checkpoint(self.directory, snap, keep=self.keep)
        except ck.CheckpointError as exc:
            log.error("%s: %s step %d not stored: %s", key, snap.robot_id, snap.step, exc.reason)
            return None
        except OSError as exc:
            log.error("%s step %d not stored: %s", snap.robot_id, snap.step, exc)
            return None
        self._last_stored[snap.robot_id] = (snap.step, snap.run_id)
        log.info("%s step %d -> %s", snap.robot_id, snap.step, path.name)
        return path

    def _on_query(self, query: zenoh.Query) -> None:
        # ``with``: the query is finalized on exit, so the asker's get() ends at once instead
        # of waiting for the garbage collector (or its timeout) to drop the Query object.
        with query:
            self._answer(query)

    def _answer(self, query: zenoh.Query) -> None:
        import zenoh

        asked = query.key_expr
        robots = sorted(
            {
                n.robot_id
                for p in self.directory.glob("*" + ck.SUFFIX)
                if (n := ck.CheckpointName.parse(p.name)) is not None
            }
        )
        answered = False
        for robot in robots:
            key = ck.latest_key(robot)
            if not zenoh.KeyExpr(key).intersects(asked):
                continue
            try:
                with self._lock:
                    snap, path, rejected = ck.load_latest(self.directory, robot)
            except ck.CheckpointError as exc:
                log.error("query %s: %s", asked, exc)
                continue
            for err in rejected:
                log.warning("skipped a bad checkpoint: %s", err)
            query.reply(key, ck.encode_checkpoint(snap))
            answered = True
            log.info("query %s: answered %s", asked, path.name)
        if not answered and "*" not in str(asked):
            query.reply_err(f"no good checkpoint for {asked} in {self.directory}".encode())

    def _report_folder(self) -> None:
        try:
            entries = ck.scan_directory(self.directory, self.robot_id)
        except ck.CheckpointError:
            return
        for entry in entries:
            if entry.error is not None:
                log.warning("rejected: %s", entry.error)
        for robot, (step, path) in _newest_good(entries).items():
            log.info("%s: newest good checkpoint step %d (%s)", robot, step, path.name)


def _robot_of_key(key: str) -> str | None:
    """The robot id of a ``khepera/<id>/weights`` key (None for any other key)."""
    parts = key.split("/")
    if len(parts) == 3 and (parts[0], parts[2]) == (messages.KEY_PREFIX, "weights"):
        return parts[1]
    return None


def _newest_good(entries: list[ck.ScanEntry]) -> dict[str, tuple[int, Path]]:
    """Per robot the file ``load_latest`` would pick (checkpoint-named files only)."""
    best: dict[str, tuple[int, Path]] = {}
    for e in entries:  # scan order is oldest first per robot
        if e.snapshot is not None and ck.CheckpointName.parse(e.path.name) is not None:
            best[e.snapshot.robot_id] = (e.snapshot.step, e.path)
    return best


def verify(directory: Path, robot_id: str | None, out: TextIO) -> int:
    """Print every checkpoint in ``directory`` as good or rejected; see ``--verify``."""
    write = out.write
    try:
        entries = ck.scan_directory(directory, robot_id)
    except ck.CheckpointError as exc:
        write(f"{exc}\n")
        return 2
    if not entries:
        write(f"{directory}: no checkpoint files\n")
        return 2
    for e in entries:
        if e.snapshot is not None:
            s = e.snapshot
            write(
                f"good      {e.path.name}  robot={s.robot_id} step={s.step} "
                f"states={len(s.learner.weights)} total_reward={s.total_reward:g} "
                f"goals={s.goals}\n"
            )
        else:
            assert e.error is not None
            write(f"REJECTED  {e.path.name}  {e.error.reason}\n")
    robots = {
        n.robot_id for e in entries if (n := ck.CheckpointName.parse(e.path.name)) is not None
    }
    best = _newest_good(entries)
    for robot in sorted(robots | set(best)):
        if robot in best:
            write(f"resume {robot}: {best[robot][1]} (step {best[robot][0]})\n")
        else:
            write(f"resume {robot}: NO GOOD CHECKPOINT\n")
    if robots - set(best):
        return 2
    return 1 if any(e.error is not None for e in entries) else 0
