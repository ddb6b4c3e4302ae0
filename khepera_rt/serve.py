"""``khepera-rt serve``: run the robot - the control loop, the learner and zenoh publishing.

Three ways to reach a robot, one loop:

* no ``--port`` (the default): the simulated Khepera is started as a separate process behind
  a pseudo-terminal (``khepera-rt sim``) and driven through the same async serial path as a
  real robot, in real time;
* ``--port /dev/ttyUSB0 --baud 38400``: a real robot;
* ``--fast``: the simulator in-process on a virtual clock, as fast as the code runs.

Settings come from one TOML file (``--config``; ``khepera-rt config`` prints every field with
its unit and default), then ``--set section.field=value`` overrides (or one of the paper's
Table 2 symbols, as ``experiment`` takes them: ``--set p=2``), then the dedicated flags
(``--port``, ``--baud``, ``--seed``, ``--robot-id``, ``--arena``, ``--zenoh-config``).  A bad
value names the field and why, and nothing starts.  Before a serial run the serial budget is
checked: one tick's ``N``, ``O``, ``D`` and their replies must fit in the tick period at the
configured baud.

It runs until ``--steps`` ticks are done or SIGINT/SIGTERM, then stops the motors
(``D,0,0``, acknowledged), prints the summary (``--summary FILE`` also writes it as JSON),
publishes ``stop`` and closes zenoh.  While it runs, one live status line shows steps,
total reward, goals, states, parted states, tick lateness and link health.

On a real robot a goal stops the motors and waits for the operator to carry the robot back
to the start and press Enter (or ``kill -USR1 <pid>``); the simulator resets itself.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import functools
import json
import logging
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from khepera_rt import config as config_mod
from khepera_rt import messages
from khepera_rt.config import Config, ConfigError

if TYPE_CHECKING:
    from khepera_rt import checkpoint

log = logging.getLogger("khepera_rt.serve")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``khepera-rt serve``."""
    parser.add_argument("--config", metavar="FILE", help="TOML config file (default: defaults)")
    parser.add_argument(
        "--set",
        metavar="FIELD=VALUE",
        action="append",
        default=[],
        help="override one config field, e.g. --set learner.vigilance=2.5, or a Table 2 "
        "symbol (p, tau, w0, N, c), e.g. --set p=2.5 (repeatable)",
    )
    parser.add_argument("--steps", type=int, metavar="N", help="stop after N ticks")
    parser.add_argument(
        "--fast",
        action="store_true",
        help="in-process simulator on a virtual clock, as fast as possible",
    )
    parser.add_argument("--port", metavar="DEV", help="serial device of a real robot")
    parser.add_argument(
        "--sim-port",
        metavar="DEV",
        help="a simulated robot already served there (one of khepera-rt sim --robots N's "
        "ptys): driven as the simulator serve would start (it resets itself), neither started "
        "nor stopped by serve",
    )
    parser.add_argument("--baud", type=int, metavar="BAUD", help="serial line speed")
    parser.add_argument("--seed", type=int, metavar="N", help="seed of every random generator")
    parser.add_argument("--robot-id", metavar="ID", help="robot name in the zenoh keys")
    parser.add_argument("--arena", metavar="NAME|FILE", help="simulator arena")
    parser.add_argument("--zenoh-config", metavar="FILE", help="full zenoh configuration (JSON5)")
    parser.add_argument("--summary", metavar="FILE", help="also write the summary as JSON")
    parser.add_argument("--no-bus", action="store_true", help="run without zenoh")
    parser.add_argument(
        "--resume",
        metavar="PATH|zenoh",
        help="continue from a checkpoint file or folder, or 'zenoh' (the checkpoint service)",
    )
    parser.add_argument("--checkpoint-dir", metavar="DIR", help="write checkpoints here")
    parser.add_argument(
        "--checkpoint-every",
        type=int,
        metavar="K",
        help="checkpoint every K ticks (default: runtime.weights_every)",
    )
    parser.add_argument(
        "--sim-arg",
        metavar="ARG",
        action="append",
        default=[],
        help="extra argument for the simulator process, e.g. a fault-injection flag "
        "(repeatable; use --sim-arg=--flag for one that starts with '-')",
    )
    parser.add_argument(
        "--status",
        choices=("auto", "live", "lines", "off"),
        default="auto",
        help="status display: live line on a terminal, else a line every few s (auto)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log every event")


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)
"""Signals that end serve cleanly (motors stopped): Ctrl-C, systemd's stop, a closed terminal
or dropped ssh session (SIGHUP), Ctrl-\\."""


class UsageError(ValueError):
    """A flag that cannot be used; says which and why."""


def build_config(args: argparse.Namespace) -> Config:
    """The config of this run: the file, then ``--set``, then the dedicated flags."""
    config = config_mod.load(args.config)
    overrides: dict[str, Any] = {}
    for text in args.set:
        dotted, value = config_mod.parse_override(text)  # the paper's symbols too, as experiment
        overrides[dotted] = value
    if overrides:
        config = config_mod.with_overrides(config, overrides, "--set")
    flags: dict[str, tuple[str, Any]] = {
        "serial.port": ("--port", args.port),
        "serial.baud": ("--baud", args.baud),
        "runtime.seed": ("--seed", args.seed),
        "bus.robot_id": ("--robot-id", args.robot_id),
        "sim.arena": ("--arena", args.arena),
        "bus.zenoh_config": ("--zenoh-config", args.zenoh_config),
    }
    for dotted, (flag, value) in flags.items():
        if value is not None:
            config = config_mod.with_overrides(config, {dotted: value}, flag)
    return config


def check_usage(args: argparse.Namespace, config: Config) -> None:
    """Refuse flag combinations and values that cannot work (before anything starts)."""
    if args.steps is not None and args.steps < 1:
        raise UsageError(f"--steps: must be at least 1, got {args.steps}")
    if args.checkpoint_every is not None and args.checkpoint_every < 1:
        raise UsageError(f"--checkpoint-every: must be at least 1, got {args.checkpoint_every}")
    if args.fast and config.serial.port:
        raise UsageError("--fast runs the in-process simulator: it cannot drive --port")
    if config.share.enabled and args.no_bus:
        raise UsageError("share.enabled: robots share what they learn over zenoh: drop --no-bus")
    if args.resume == "zenoh" and args.no_bus:
        raise UsageError("--resume zenoh asks the checkpoint service over zenoh: drop --no-bus")
    if args.sim_arg and (args.fast or config.serial.port):
        raise UsageError("--sim-arg: only for the simulator process (no --port, no --fast)")
    if args.sim_port and (args.fast or config.serial.port or args.sim_arg):
        raise UsageError("--sim-port: a simulator already running: no --port, --fast, --sim-arg")
    if args.zenoh_config and not Path(args.zenoh_config).is_file():
        raise UsageError(f"--zenoh-config: no such file {args.zenoh_config}")
    if args.resume and args.resume != "zenoh":
        path = Path(args.resume)
        if not path.exists():
            raise UsageError(f"--resume: no such checkpoint file or folder {path}")
    if not args.fast:
        from khepera_rt.client import action_speeds, check_serial_budget

        try:
            check_serial_budget(
                config.serial.baud,
                config.runtime.tick_period,
                margin=config.serial.budget_margin,
                action_speeds=action_speeds(config.actions),
                actions=config.actions,
            )
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    if config.serial.reply_timeout >= config.runtime.tick_period:
        raise UsageError(
            f"serial.reply_timeout: {config.serial.reply_timeout:g} s must be shorter than "
            f"runtime.tick_period ({config.runtime.tick_period:g} s), or a dead link keeps the "
            "robot moving for several periods before the motors are stopped"
        )
    if not config.serial.port:
        from khepera_rt.sim.arena import ArenaError, load_arena

        try:
            load_arena(config.sim.arena)
        except ArenaError as exc:
            raise UsageError(f"--arena: {exc}") from None
    # Rewards and w0 beyond checkpoint.MAX_ABS_REWARD (weights every checkpoint would refuse as
    # absurd) are refused where the config is loaded: config.MAX_ABS_REWARD.
    if args.checkpoint_dir:
        _probe_folder(Path(args.checkpoint_dir), "--checkpoint-dir")
        if not args.resume:
            _refuse_mixing_runs(Path(args.checkpoint_dir), config.bus.robot_id)
    if args.summary:
        parent = Path(args.summary).resolve().parent
        if not parent.is_dir():
            raise UsageError(f"--summary: folder {parent} does not exist")
        if not os.access(parent, os.W_OK):
            raise UsageError(f"--summary: folder {parent} is not writable")


def _refuse_mixing_runs(path: Path, robot_id: str) -> None:
    """A fresh run must not write into a folder holding another run of the same robot.  The
    store keeps the two apart (neither prunes the other; a resume takes the run written last),
    but a fresh start where a run could be continued is most likely a forgotten ``--resume``,
    and the older run would be left behind in the folder for good."""
    from khepera_rt import checkpoint

    held = [
        name
        for p in path.glob("*" + checkpoint.SUFFIX)
        if (name := checkpoint.CheckpointName.parse(p.name)) is not None
        and name.robot_id == robot_id
    ]
    if held:
        newest = max(n.step for n in held)
        raise UsageError(
            f"--checkpoint-dir: {path} already holds {len(held)} checkpoint(s) of robot "
            f"{robot_id!r} (newest at step {newest}); continue that run with --resume {path}, "
            "or give a fresh run an empty folder"
        )


def _probe_folder(path: Path, flag: str) -> None:
    """Create ``path`` if need be and check a file can be written there, before the run."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe-"):
            pass
    except OSError as exc:
        raise UsageError(f"{flag}: cannot write checkpoints in {path}: {exc}") from None


def main(args: argparse.Namespace) -> int:
    """``khepera-rt serve``."""
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        config = build_config(args)
        check_usage(args, config)
    except (ConfigError, UsageError) as exc:
        print(f"khepera-rt serve: {exc}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(serve(config, args))
    except StartError as exc:
        print(f"khepera-rt serve: {exc}", file=sys.stderr)
        return 2


def scheduling() -> tuple[bool, str]:
    """Whether this process runs under a real-time policy, and a line saying what it got.

    The 0.1 s tick is an asyncio timer: on a busy host an ordinary process wakes late by a
    few ms (p99 about 2.6 ms with two CPU hogs, tests/benchmarks/bench_serve.py --hogs 2),
    a SCHED_FIFO one by well under 1 ms.  The systemd unit asks for SCHED_FIFO.
    """
    try:
        policy = os.sched_getscheduler(0)
        priority = os.sched_getparam(0).sched_priority
        nice = os.getpriority(os.PRIO_PROCESS, 0)
    except (AttributeError, OSError) as exc:  # not Linux, or not allowed to ask
        return False, f"unknown ({exc})"
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
    for name in ("SCHED_BATCH", "SCHED_IDLE"):
        if hasattr(os, name):
            names[getattr(os, name)] = name
    name = names.get(policy, f"policy {policy}")
    if policy in (os.SCHED_FIFO, os.SCHED_RR):
        return True, f"{name} priority {priority} (real-time: the tick holds under CPU load)"
    return False, (
        f"{name}, nice {nice}: not real-time, so under CPU load a tick can start a few ms late "
        "(deploy/systemd/khepera-rt-serve.service asks for SCHED_FIFO; by hand: "
        "chrt -f 50 khepera-rt serve ...)"
    )


class StartError(RuntimeError):
    """Something needed before the first tick could not be set up; nothing was started."""


@dataclass
class _Resources:
    """What serve opened, closed in reverse on the way out."""

    session: Any = None
    publisher: Any = None
    client: Any = None
    sim_process: subprocess.Popen[bytes] | None = None
    firmware: Any = None
    """The in-process simulated firmware (``--fast``), whose pose is read directly."""
    cleanups: list[Any] = field(default_factory=list)


async def serve(config: Config, args: argparse.Namespace, stoppers: list[Any] | None = None) -> int:
    """Set up, run and shut down one serve; returns the exit status.

    With ``stoppers`` (several serves on one loop: ``khepera-rt fleet --per-process``) it
    installs no signal handlers but appends its stop callback (``stop(signal_name)``) there,
    for the caller's handlers to call.
    """

    res = _Resources()
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    started = time.monotonic()
    stop_reason = ["steps done"]

    def on_signal(name: str) -> None:
        if not stop.is_set():
            stop_reason[0] = name
        stop.set()

    if stoppers is not None:
        stoppers.append(on_signal)
    for sig in STOP_SIGNALS if stoppers is None else ():
        loop.add_signal_handler(sig, on_signal, sig.name)
    try:
        try:
            resume, resumed_from = await _open_bus_and_resume(config, args, res)
            run_id = _run_id(args, resume)
            control = await _connect(config, args, res, resume, stop, run_id)
        except StartError:
            raise
        except Exception as exc:
            raise StartError(str(exc)) from exc
        if res.publisher is not None:
            from khepera_rt import bus

            res.publisher.serve_weights(
                bus.loop_provider(loop, control.snapshot, lambda: res.publisher.last_weights)
            )
        if resume is not None:
            from khepera_rt.checkpoint import describe_run

            of_run = describe_run(resume.run_id)
            went_on = "" if run_id == resume.run_id else f", continued as run {run_id}"
            control.publish_event("resumed", f"step {resume.step} of {of_run}{went_on}")
            with contextlib.suppress(OSError):  # stdout may be gone; the run goes on
                print(
                    f"resumed from {resumed_from} at step {resume.step}, {of_run}{went_on}",
                    flush=True,
                )
        if res.publisher is not None and not config.serial.port:
            _publish_sim_geometry(config, control, res)
        sharing = (
            _Sharing(config, control, res.session)
            if config.share.enabled and res.session is not None
            else None
        )
        if not args.fast:
            realtime, how = scheduling()
            if realtime:
                log.info("scheduling: %s", how)
            elif config.serial.port:
                log.warning("scheduling: %s", how)
            else:  # the simulated robot: worth knowing, nothing to fix
                log.info("scheduling: %s", how)
        checkpoints = _Checkpointer(args, config, control)
        control.on_step = checkpoints.on_step if checkpoints.enabled else None
        status = _Status(args, control, res)
        status_task = asyncio.create_task(status.run(stop))
        outcome = 0
        try:
            await control.run(args.steps, stop)
        except Exception as exc:
            log.error("serve stopped on an error: %r", exc)
            stop_reason[0] = f"error: {exc!r}"
            outcome = 1
        finally:
            status.done = True
            status_task.cancel()
            # the status line may have died (a closed stdout: BrokenPipeError); that must
            # never keep the motors from being stopped below
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await status_task
        # the snapshot first: it must hold the motors as the last tick left them, so that a
        # resumed --fast run continues exactly; then the motors stop.
        final_snapshot = control.snapshot() if outcome == 0 and control.steps > 0 else None
        if (
            final_snapshot is not None
            and res.publisher is not None
            and control.steps % config.runtime.weights_every
        ):
            # the checkpoint service keeps the run's last tick too, not only the last K-th
            res.publisher.publish(final_snapshot)
        if outcome == 0:
            motors_stopped = await control.shutdown(stop_reason[0])
        else:  # run() tried already on its way out; try again and learn the result
            motors_stopped = await control.stop_motors()
        if (
            final_snapshot is not None
            and checkpoints.enabled
            and control.steps != checkpoints.last_step
        ):
            await checkpoints.write(final_snapshot)
        await checkpoints.wait()
        summary = control.summary()
        summary.update(
            motors_stopped=motors_stopped,
            stop_reason=stop_reason[0],
            mode=_mode(args, config),
            run_id=run_id,
            duration_s=round(time.monotonic() - started, 3),
            link_health=_health(res.client),
            checkpoints_written=checkpoints.written,
        )
        if sharing is not None:
            summary.update(shares=sharing.counts())
        if args.summary:
            Path(args.summary).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        with contextlib.suppress(OSError):  # stdout may be gone; the summary file is written
            status.final(summary)
        return outcome if motors_stopped or outcome else 1
    finally:
        for sig in STOP_SIGNALS if stoppers is None else ():
            loop.remove_signal_handler(sig)
        await _close(res)


def _run_id(args: argparse.Namespace, resume: messages.WeightsSnapshot | None) -> str:
    """This run's id: a fresh one, or the resumed run's.

    A resume from a folder or from zenoh takes the newest good checkpoint of its run, so the
    run goes on under the same id and its checkpoints keep being pruned together.  A resume
    from a named file may start from any point of a run: it is a new run (a branch), or its
    checkpoints would interleave with the newer ones of the run it came from.  A snapshot
    without a run id (an older khepera-rt) gets a fresh one.
    """
    fresh = uuid.uuid4().hex[:12]
    if resume is None or not resume.run_id:
        return fresh
    if args.resume != "zenoh" and not Path(args.resume).is_dir():
        return fresh
    return resume.run_id


def _mode(args: argparse.Namespace, config: Config) -> str:
    if args.fast:
        return "fast"
    return "serial" if config.serial.port else "pty-sim"


def _health(client: Any) -> dict[str, Any]:
    health = getattr(client, "health", None)
    return health.as_dict() if health is not None and hasattr(health, "as_dict") else {}


async def _open_bus_and_resume(
    config: Config, args: argparse.Namespace, res: _Resources
) -> tuple[messages.WeightsSnapshot | None, str]:
    """Open zenoh (unless ``--no-bus``) and load the ``--resume`` snapshot, with where it came
    from (the checkpoint file, or ``zenoh``)."""
    if not args.no_bus:
        from khepera_rt import bus

        try:
            res.session = bus.open_session(config.bus, "serve")
            # refuses a robot id another serve holds on the bus, before anything starts
            res.publisher = bus.BusPublisher(
                res.session, config.bus.robot_id, alive_settle_s=bus.alive_settle_s(config.bus)
            )
        except bus.BusError as exc:
            raise StartError(str(exc)) from None
    if not args.resume:
        return None, ""
    from khepera_rt import checkpoint

    try:
        if args.resume == "zenoh":
            latest = await checkpoint.query_latest_async(res.session, config.bus.robot_id)
            return latest, "zenoh (the checkpoint service)"
        if Path(args.resume).is_dir():
            picked = checkpoint.pick_latest(args.resume, config.bus.robot_id)
            snapshot, path, rejected = picked.snapshot, picked.path, picked.rejected
            _say_runs(picked)
        else:
            snapshot, path, rejected = checkpoint.resolve(args.resume, config.bus.robot_id)
    except (checkpoint.CheckpointError, ValueError) as exc:
        raise StartError(f"--resume: {exc}") from None
    for bad in rejected:
        log.warning("skipped a bad checkpoint: %s", bad)
    return snapshot, str(path)


def _say_runs(picked: checkpoint.Latest) -> None:
    """Warn when the folder holds other runs of the robot: which one a resume took and why
    (never another run's snapshot without a word)."""
    from khepera_rt.checkpoint import describe_run

    taken = describe_run(picked.run_id)
    for run in picked.passed_over:
        log.warning(
            "--resume: %s was written last but has no good checkpoint; taking %s instead",
            describe_run(run),
            taken,
        )
    others = [r for r in picked.other_runs if r not in picked.passed_over]
    if others:
        log.warning(
            "--resume: the folder also holds %s of robot %r; taking %s, whose checkpoint was "
            "written last (resume another run from one of its files)",
            ", ".join(describe_run(r) for r in others),
            picked.snapshot.robot_id,
            taken,
        )


async def _connect(
    config: Config,
    args: argparse.Namespace,
    res: _Resources,
    resume: messages.WeightsSnapshot | None,
    stop: asyncio.Event,
    run_id: str,
) -> Any:
    """Reach the robot (in-process, pty simulator or real port) and build the loop."""
    from khepera_rt import runtime
    from khepera_rt.client import RobotClient
    from khepera_rt.transport import LinkError, SerialTransport

    publisher = res.publisher
    if args.fast:
        control, res.firmware = await runtime.build_fast_loop(
            config, publisher=publisher, resume=resume, run_id=run_id
        )
        res.client = control.client
        return control
    port: str | None = config.serial.port or args.sim_port
    if port is None:
        from khepera_rt.sim.pty import spawn_sim_process

        sim_seed, _, _ = runtime.seeds(config.runtime.seed)
        # A stable symlink to the pty: a simulated "replug" (a new pty after --vanish-after)
        # appears at the same path, as a udev rule gives a real robot's adapter.
        tmp = tempfile.TemporaryDirectory(prefix="khepera-sim-")
        res.cleanups.append(tmp.cleanup)
        link = str(Path(tmp.name) / "khepera")
        sim_args = [
            "--arena", config.sim.arena, "--seed", str(sim_seed), "--baud",
            str(config.serial.baud), "--link", link, "--exit-with-parent",
            *([] if config.sim.noise else ["--no-noise"]), *args.sim_arg,
        ]  # fmt: skip
        # its own session: a Ctrl-C on the terminal must reach serve only, which then stops
        # the motors through the simulator and stops it last
        proc, _pty_path = await asyncio.to_thread(
            functools.partial(spawn_sim_process, *sim_args, new_session=True)
        )
        res.sim_process = proc
        _drain_output(proc)
        port = link
    assert port is not None
    control_ref: list[Any] = []

    def on_fault(kind: str, message: str) -> None:
        # faults the client recovers from by itself (extra lines after the replies) are
        # only counted there; the loop publishes the ones that fail a tick
        if control_ref:
            log.info("link fault %s: %s", kind, message)

    client = RobotClient(
        SerialTransport(port, config.serial.baud),
        reply_timeout=config.serial.reply_timeout,
        on_fault=on_fault,
    )
    res.client = client
    try:
        await client.open()
    except LinkError as exc:
        raise StartError(str(exc)) from None
    operator = runtime.OperatorReset(client, stop)

    reset_robot: runtime.ResetRobot
    if config.serial.port:
        # A real robot: an operator carries it back. Simulator-only commands are never sent
        # to it (its answer to them is not documented well enough to rely on).
        _wire_operator(operator)
        reset_robot = operator
    else:
        reset_robot = client.sim_reset  # the simulator puts itself back at the start
    control = runtime.build_loop(
        config, client, clock=runtime.RealClock(), publisher=publisher, resume=resume,
        reset_robot=reset_robot, run_id=run_id,
    )  # fmt: skip
    control_ref.append(control)
    return control


def _publish_sim_geometry(config: Config, control: Any, res: _Resources) -> None:
    """The simulator's arena on ``khepera/<id>/sim/arena`` (put now, answered on a ``get``)
    and, every ``sim.pose_every`` ticks, its true pose on ``khepera/<id>/sim/pose``."""
    from khepera_rt.sim.arena import load_arena

    res.publisher.serve_arena(sim_arena_message(config.bus.robot_id, load_arena(config.sim.arena)))
    if config.sim.pose_every <= 0:
        return
    read: Any
    if res.firmware is not None:
        robot = res.firmware.robot

        async def read() -> tuple[float, float, float]:
            x, y, theta = robot.pose  # in-process: the pose as of this tick's action, no I/O
            return x, y, math.degrees(theta)

    else:
        client = res.client

        async def read() -> tuple[float, float, float] | None:
            pose = await client.sim_pose()  # one @POSE exchange on the serial line
            return None if pose is None else (pose[0], pose[1], pose[2] / 1000.0)

    control.after_action = _PosePoller(
        res.publisher, config.bus.robot_id, config.sim.pose_every, read,
        control.clock, config.runtime.tick_period,
    )  # fmt: skip


def sim_arena_message(robot_id: str, arena: Any) -> messages.SimArena:
    """A :class:`~khepera_rt.messages.SimArena` of a loaded :class:`~khepera_rt.sim.arena.Arena`."""
    from khepera_rt.sim.arena import BODY_RADIUS_MM

    def shape(polygon: Any) -> messages.ArenaShape:
        return messages.ArenaShape(
            name=polygon.name,
            points=[(float(x), float(y)) for x, y in polygon.points],
            height_mm=polygon.height,
        )

    region = arena.start_region
    return messages.SimArena(
        robot_id=robot_id,
        name=arena.name,
        description=arena.description,
        boundary=shape(arena.boundary),
        obstacles=[shape(o) for o in arena.obstacles],
        lamp=(float(arena.lamp[0]), float(arena.lamp[1])),
        lamp_height_mm=arena.lamp_height,
        goal_center=(float(arena.goal_center[0]), float(arena.goal_center[1])),
        goal_radius_mm=float(arena.goal_radius),
        start_pose=None if arena.start_pose is None else tuple(arena.start_pose),
        start_region=None if region is None else (tuple(region.x), tuple(region.y)),
        body_radius_mm=BODY_RADIUS_MM,
    )


class _PosePoller:
    """``ControlLoop.after_action``: the true pose every ``every`` ticks, after the action.

    On the pty simulator this is one ``@POSE`` exchange (about 27 characters on the wire), made
    only while a subscriber wants the pose and the tick has used less than half its period, so
    it never delays the next tick; a
    failed exchange is counted by the client like any other and the pose is skipped.
    """

    def __init__(
        self, publisher: Any, robot_id: str, every: int,
        read: Any, clock: Any, period: float,
    ) -> None:  # fmt: skip
        self.publisher = publisher
        self.robot_id = robot_id
        self.every = every
        self.read = read
        self.clock = clock
        self.budget = period / 2
        self.published = 0
        self.skipped = 0

    async def __call__(self, step: int, now: float) -> None:
        from khepera_rt.transport import LinkError

        if step % self.every:
            return
        if not self.publisher.has_subscribers(messages.SimPose):
            return  # nobody looks at the pose: no @POSE exchange on the serial line
        if self.clock.now() - now > self.budget:
            self.skipped += 1
            return
        try:
            pose = await self.read()
        except LinkError as exc:
            log.debug("no pose on tick %d: %s", step, exc)
            self.skipped += 1
            return
        if pose is None:  # not a simulator after all (Command not found): stop asking
            self.every = 1 << 62
            return
        self.publisher.publish(
            messages.SimPose(
                robot_id=self.robot_id, step=step, time=now,
                x_mm=float(pose[0]), y_mm=float(pose[1]), heading_deg=float(pose[2]),
            )
        )  # fmt: skip
        self.published += 1


class _Sharing:
    """Learning together (``[share]``, :mod:`khepera_rt.learn.sharing`): at each goal the
    goal's credit goes to ``khepera/<id>/share/credit``; the other robots' shares, checked on
    zenoh's thread as they arrive, are merged at the start of the next tick.  Each merge and
    each refusal is an event (``share_merged``, ``share_refused``) and a log line; refusals
    after the first :data:`REFUSALS_LOGGED` are logged every 100th only (a flood must not
    flood the log), and counted in the summary."""

    REFUSALS_LOGGED = 20

    def __init__(self, config: Config, control: Any, session: Any) -> None:
        import zenoh

        from khepera_rt.learn import sharing

        self._sharing = sharing
        self.control = control
        self.robot_id = config.bus.robot_id
        self.inbox = sharing.ShareInbox(
            sharing.Receiver.of(control.agent, config, self.robot_id), config.share.fraction
        )
        self.sent = 0

        def on_sample(sample: Any) -> None:
            self.inbox.offer(str(sample.key_expr), sample.payload.to_bytes())

        # REMOTE: this robot's own shares are not delivered back to it
        self._subscriber = session.declare_subscriber(
            sharing.SUBSCRIBE_KEY, on_sample, allowed_origin=zenoh.Locality.REMOTE
        )
        control.before_tick = self.merge
        control.after_goal = self.publish_goal

    def publish_goal(self) -> None:
        c = self.control
        msg = self._sharing.share_of(
            c.agent, self.robot_id, step=c.steps, time=c.clock.now(), goal=c.goals,
            run_id=c.run_id,
        )  # fmt: skip
        if msg is not None:
            c.publisher.publish(msg)
            self.sent += 1

    def merge(self) -> None:
        for item in self.inbox.drain(self.control.agent):
            if isinstance(item, self._sharing.Merged):
                detail = f"from {item.robot_id} goal {item.goal}: {item.rules} rules"
                log.info("share merged %s", detail)
                self.control.publish_event("share_merged", detail)
                continue
            n = self.inbox.refused
            if n <= self.REFUSALS_LOGGED or n % 100 == 0:
                more = f" ({n} refused so far)" if n > self.REFUSALS_LOGGED else ""
                log.warning("share refused on %s: %s%s", item.key[:100], item.reason, more)
                self.control.publish_event("share_refused", f"{item.key[:100]}: {item.reason}")

    def counts(self) -> dict[str, int]:
        return {"sent": self.sent, **self.inbox.counts()}


def _drain_output(proc: subprocess.Popen[bytes]) -> None:
    """Read the simulator's stdout and stderr into the log, so a full pipe never stalls it."""

    def pump(stream: Any, name: str) -> None:
        with contextlib.suppress(ValueError, OSError):
            for raw in iter(stream.readline, b""):
                log.info("sim %s: %s", name, raw.decode(errors="replace").rstrip())

    for stream, name in ((proc.stdout, "stdout"), (proc.stderr, "stderr")):
        if stream is not None:
            threading.Thread(target=pump, args=(stream, name), daemon=True).start()


def _wire_operator(operator: Any) -> None:
    """Enter on a terminal stdin or SIGUSR1 tells a waiting goal reset the robot is back."""
    loop = asyncio.get_running_loop()
    loop.add_signal_handler(signal.SIGUSR1, operator.release)
    if sys.stdin is not None and sys.stdin.isatty():

        def on_stdin() -> None:
            line = sys.stdin.readline()
            if line == "":
                loop.remove_reader(sys.stdin.fileno())
            if operator.waiting:
                operator.release()

        loop.add_reader(sys.stdin.fileno(), on_stdin)


async def _close(res: _Resources) -> None:
    if res.client is not None:
        with contextlib.suppress(Exception):
            await res.client.close()
    if res.sim_process is not None:
        from khepera_rt.sim.pty import stop_sim_process

        await asyncio.to_thread(stop_sim_process, res.sim_process)
    if res.publisher is not None:
        res.publisher.close()
    if res.session is not None:
        with contextlib.suppress(Exception):
            res.session.close()
    for cleanup in reversed(res.cleanups):
        with contextlib.suppress(Exception):
            cleanup()


class _Checkpointer:
    """Periodic checkpoints: the snapshot on the loop at a tick boundary, the file in a thread
    (fsync must never delay a tick)."""

    def __init__(self, args: argparse.Namespace, config: Config, control: Any) -> None:
        self.directory = args.checkpoint_dir
        self.enabled = self.directory is not None
        self.every = args.checkpoint_every or config.runtime.weights_every
        self.control = control
        self.written = 0
        self.last_step = -1
        self._pending: set[asyncio.Task[None]] = set()

    def on_step(self, steps: int) -> None:
        if steps % self.every == 0:
            self.last_step = steps
            task = asyncio.ensure_future(self.write(self.control.snapshot()))
            self._pending.add(task)
            task.add_done_callback(self._pending.discard)

    async def write(self, snapshot: messages.WeightsSnapshot) -> None:
        from khepera_rt import checkpoint

        try:
            await asyncio.to_thread(checkpoint.write_checkpoint, self.directory, snapshot)
        except (OSError, checkpoint.CheckpointError) as exc:
            # a full disk or a snapshot that fails validation: say so, keep running (the next
            # interval tries again; the previous checkpoint is untouched)
            log.error("checkpoint not written to %s: %s", self.directory, exc)
            return
        self.written += 1

    async def wait(self) -> None:
        if self._pending:
            await asyncio.gather(*self._pending, return_exceptions=True)


class _Status:
    """The live status line (a terminal) or a status line every few seconds (a log)."""

    def __init__(self, args: argparse.Namespace, control: Any, res: _Resources) -> None:
        self.control = control
        self.res = res
        mode = args.status
        if mode == "auto":
            mode = "live" if sys.stdout.isatty() else "lines"
        self.mode = mode
        self.interval = 0.25 if mode == "live" else 5.0
        self.out: TextIO = sys.stdout
        self.done = False

    def line(self) -> str:
        c = self.control
        stats = c.lateness_stats()
        health = getattr(self.res.client, "health", None)
        faults = c.link_faults
        link = "ok" if c.link_ok else "DOWN"
        if health is not None and not c.link_ok:
            link += f" ({health.last_error[:40]})"
        episode = "-" if c.last_episode_steps is None else str(c.last_episode_steps)
        return (
            f"step {c.steps}  reward {c.total_reward:g}  goals {c.goals} "
            f"(last episode {episode} steps, this one {max(0, c.episode_steps)})  "
            f"states entered {c.states_entered()} ({c.agent.n_parted} parted)  "
            f"late {stats.last * 1e3:.2f} ms (p99 {stats.p99 * 1e3:.2f}, missed {c.missed_ticks})"
            f"  link {link}, {faults} faults"
        )

    async def run(self, stop: asyncio.Event) -> None:
        if self.mode == "off":
            return
        while not self.done:
            await asyncio.sleep(self.interval)
            try:
                if self.mode == "live":
                    self.out.write("\r\x1b[K" + self.line())
                else:
                    self.out.write(self.line() + "\n")
                self.out.flush()
            except OSError as exc:  # stdout closed (| head, a dead terminal): go quiet
                log.warning("status line stopped: %s", exc)
                return

    def final(self, summary: dict[str, Any]) -> None:
        if self.mode == "live":
            self.out.write("\r\x1b[K")
        keys = (
            "steps", "total_reward", "goals", "last_episode_steps", "collisions",
            "obstacle_penalties", "turn_penalties", "states_entered", "parted_states",
            "missed_ticks", "link_faults", "motors_stopped",
        )  # fmt: skip
        text = ", ".join(
            f"{k.replace('_', ' ')} {'-' if summary[k] is None else summary[k]}" for k in keys
        )
        lat = (
            f"tick lateness median {summary['lateness_median_s'] * 1e3:.2f} ms, "
            f"p99 {summary['lateness_p99_s'] * 1e3:.2f} ms, "
            f"max {summary['lateness_max_s'] * 1e3:.2f} ms"
        )
        self.out.write(f"summary ({summary['stop_reason']}): {text}; {lat}\n")
        self.out.flush()
