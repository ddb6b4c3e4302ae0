"""``khepera-rt checkpoint``: store every robot's learner snapshots, serve the newest on request.

The service subscribes to ``khepera/<id>/weights`` (every robot, or ``--robot-id``), writes each
snapshot it keeps as a crash-safe checkpoint file in ``--dir`` (see :mod:`khepera_rt.checkpoint`)
keeping the ``--keep`` newest per robot and run, and answers the zenoh query
``khepera/<id>/checkpoint/latest`` with the checkpoint a resume from the folder would take (the
newest good one of the run written last; the file name rides along as the reply's attachment),
so a runtime on another host can ``serve --resume zenoh``.  Two runs of one robot (its run ids
differ) never prune each other's files.  It reads only published messages: a snapshot that
fails validation (:func:`khepera_rt.checkpoint.validate_snapshot`: shapes, and every counter
and weight within what a run can produce), or whose robot id is not the one in the key it
arrived on, is logged and not stored.

``khepera-rt checkpoint --verify DIR`` checks a folder instead (after a crash, say): it prints
every file as good or rejected with the reason, each run of each robot with its newest good
checkpoint, and the checkpoint each robot would resume from.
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
        help="checkpoints kept per robot and run; older ones of the run are pruned after a new "
        "one is durable (default 5)",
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
        help="check every checkpoint in DIR, print good/rejected and why, each run's newest "
        "good one and what a resume takes, and exit "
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
    _bus.stop_on_signals(stop, signal.SIGTERM, signal.SIGINT)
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
        self._last_stored: dict[tuple[str, str], int] = {}  # (robot, run_id) -> step
        self._lock = threading.Lock()  # one writer or reader of the folder at a time

    def run(self, session: zenoh.Session, stop: threading.Event) -> None:
        """Serve until ``stop`` is set: the zenoh callbacks enqueue, this thread writes."""
        self.directory.mkdir(parents=True, exist_ok=True)
        self._report_folder()
        who = self.robot_id or "*"
        sub = session.declare_subscriber(messages.key(who, "weights"), self._on_sample)
        qbl = session.declare_queryable(ck.latest_key(who), self._on_query)
        log.info(
            "storing khepera/%s/weights in %s, keeping %d per robot and run",
            who,
            self.directory,
            self.keep,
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
        run = (snap.robot_id, snap.run_id)
        last = self._last_stored.get(run)
        if last is not None:
            if last == snap.step:
                return None  # the same snapshot again (e.g. published on demand)
            if self.every and snap.step < last + self.every:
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
        self._last_stored[run] = snap.step
        log.info("%s %s step %d -> %s", snap.robot_id, ck.describe_run(snap.run_id), snap.step,
                 path.name)  # fmt: skip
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
                    latest = ck.pick_latest(self.directory, robot)
            except ck.CheckpointError as exc:
                log.error("query %s: %s", asked, exc)
                continue
            for err in latest.rejected:
                log.warning("skipped a bad checkpoint: %s", err)
            # The file name (its write time) lets an asker with several repliers tell which
            # run was written last, as a resume from this folder does.
            query.reply(
                key, ck.encode_checkpoint(latest.snapshot), attachment=latest.path.name.encode()
            )
            answered = True
            log.info("query %s: answered %s%s", asked, latest.path.name, _runs_note(latest))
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
        for robot, latest in _resume_choices(entries).items():
            if isinstance(latest, ck.Latest):
                log.info(
                    "%s: a resume takes step %d (%s)%s",
                    robot,
                    latest.snapshot.step,
                    latest.path.name,
                    _runs_note(latest),
                )


def _runs_note(latest: ck.Latest) -> str:
    """``", run R; the folder also holds run S"`` and the like: what a pick passed over."""
    note = f", {ck.describe_run(latest.run_id)}"
    if latest.passed_over:
        note += "; passed over " + ", ".join(
            f"{ck.describe_run(r)} (written later, no good checkpoint)" for r in latest.passed_over
        )
    others = [r for r in latest.other_runs if r not in latest.passed_over]
    if others:
        note += "; the folder also holds " + ", ".join(ck.describe_run(r) for r in others)
    return note


def _robot_of_key(key: str) -> str | None:
    """The robot id of a ``khepera/<id>/weights`` key (None for any other key)."""
    return messages.robot_of(key, "weights")


def _resume_choices(entries: list[ck.ScanEntry]) -> dict[str, ck.Latest | ck.CheckpointError]:
    """Per robot what a resume from the folder takes (``pick_latest``'s rule over the scanned
    files, checkpoint-named ones only), or why there is none."""
    results = {e.path: e for e in entries}

    def load(path: Path) -> messages.WeightsSnapshot:
        entry = results[path]
        if entry.snapshot is None:
            assert entry.error is not None
            raise entry.error
        return entry.snapshot

    by_robot: dict[str, list[tuple[ck.CheckpointName, Path]]] = {}
    for e in entries:
        name = ck.CheckpointName.parse(e.path.name)
        if name is not None:
            by_robot.setdefault(name.robot_id, []).append((name, e.path))
    choices: dict[str, ck.Latest | ck.CheckpointError] = {}
    for robot, files in sorted(by_robot.items()):
        try:
            choices[robot] = ck.choose_latest(files, load, robot)
        except ck.CheckpointError as exc:
            choices[robot] = exc
    return choices


def _run_of(entry: ck.ScanEntry) -> tuple[str, str] | None:
    """(robot, run) of a scanned checkpoint-named file: the content's, else the name's; None
    for a rejected file whose name carries no run (its run cannot be known)."""
    name = ck.CheckpointName.parse(entry.path.name)
    if name is None:
        return None
    if entry.snapshot is not None:
        return entry.snapshot.robot_id, entry.snapshot.run_id
    return (name.robot_id, name.run_id) if name.run_id else None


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
                f"good      {e.path.name}  robot={s.robot_id} run={s.run_id or '-'} "
                f"step={s.step} states={len(s.learner.weights)} "
                f"total_reward={s.total_reward:g} goals={s.goals}\n"
            )
        else:
            assert e.error is not None
            write(f"REJECTED  {e.path.name}  {e.error.reason}\n")
    # Per run: how many files, and its newest good one (steps compare only within a run).
    runs: dict[tuple[str, str], list[ck.ScanEntry]] = {}
    for e in entries:
        of = _run_of(e)
        if of is not None:
            runs.setdefault(of, []).append(e)
    for (robot, run), members in sorted(runs.items()):
        good = [e for e in members if e.snapshot is not None]
        counts = f"{len(good)} good, {len(members) - len(good)} rejected"
        if good:
            newest = max(good, key=_order)
            assert newest.snapshot is not None
            write(
                f"run {robot} {run or '-'}: {counts}; newest good {newest.path.name} "
                f"(step {newest.snapshot.step})\n"
            )
        else:
            write(f"run {robot} {run or '-'}: {counts}; NO GOOD CHECKPOINT\n")
    choices = _resume_choices(entries)
    for robot, latest in choices.items():
        if isinstance(latest, ck.Latest):
            write(
                f"resume {robot}: {latest.path} (step {latest.snapshot.step}){_runs_note(latest)}\n"
            )
        else:
            write(f"resume {robot}: NO GOOD CHECKPOINT\n")
    if any(not isinstance(latest, ck.Latest) for latest in choices.values()):
        return 2
    return 1 if any(e.error is not None for e in entries) else 0


def _order(entry: ck.ScanEntry) -> tuple[int, str]:
    name = ck.CheckpointName.parse(entry.path.name)
    assert name is not None
    return name.order
