"""``khepera-rt sim``: the simulated Khepera behind a pseudo-terminal, or an arena plot.

Serving: prints the device path as its first stdout line (flushed), then serves the serial
protocol in real time (or lockstep) until SIGINT or SIGTERM, and exits 0::

    khepera-rt sim --arena default --seed 3 --baud 38400 --link /tmp/khepera
    python -m serial.tools.miniterm /tmp/khepera 38400

Faults, for testing a client: ``--faults junk=0.05,drop=0.01,truncate=0.01,cut-last=0.01,
banner-at=5;12,banner-every=30,vanish-after=60,reappear-after=2`` or the single flags (a flag
wins over the same key in ``--faults``).  Times are simulated seconds.

When it stops it logs how far the robot went since the last command that set its wheels
(``since the last motion command: command=D,8,8 ... wheels=64.00mm``): the measure of what a
robot does by itself once its host is gone.

Several robots in one arena: ``khepera-rt sim --robots N`` serves N robots of one shared arena
(each sees the others on its IR sensors and is stopped by their bodies), each on its own pty:
it prints the N device paths, one a line, robot 1 first, then serves them all.  Robot k has
seed ``--seed + k - 1``; the start poses are drawn apart from the start region.  With
``--link L`` robot k's pty is also linked at ``L-k``.

Plotting: ``khepera-rt sim --arena aliased --plot out.png [--trajectory run.csv]`` draws the
arena, the light map, the robot with its sensors and the trajectory, and exits; a bare
``--plot`` writes ``<arena name>.png`` (here ``aliased.png``) in the current folder.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import os
import re
import signal
import sys
from pathlib import Path

from khepera_rt.sim.arena import Arena, ArenaError, arena_path, load_arena, shipped_arenas
from khepera_rt.sim.firmware import FaultPlan, SimulatedFirmware, make_firmware

PLOT_DEFAULT = Path("<arena name>.png")
"""``--plot`` given without a file (told by identity: the arena's name is known only once it
is loaded; a Path, because argparse would run a string ``const`` through ``type``)."""


def plot_path(arena_name: str) -> Path:
    """Where ``--plot`` with no file draws: ``<arena name>.png`` in the current folder, the
    name made safe for a file name (an arena file may name itself anything)."""
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", arena_name).strip("._") or "arena"
    return Path(f"{safe}.png")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = __doc__.split("\n", 2)[2]
    shipped = ", ".join(shipped_arenas())
    parser.add_argument(
        "--arena", default="default", help=f"a shipped arena ({shipped}) or a TOML file"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of every random stream")
    parser.add_argument("--robots", type=int, default=1, metavar="N",
                        help="N robots in one shared arena, each on its own pty")  # fmt: skip
    parser.add_argument("--no-noise", action="store_true", help="no sensor or wheel noise")
    parser.add_argument("--baud", type=int, default=None,
                        help="model this line speed's wire time (11 bits a character)")  # fmt: skip
    parser.add_argument(
        "--lockstep",
        type=float,
        default=None,
        metavar="TICK",
        help="reproducible clock: time stands still but for TICK s after each D",
    )
    parser.add_argument(
        "--link",
        type=Path,
        default=None,
        help="also make this symlink to the pty (stable across reappearances)",
    )
    parser.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="stop serving when the process that started this one dies (serve uses this, so "
        "a kill -9 of serve leaves no simulator behind)",
    )
    parser.add_argument(
        "--record",
        type=Path,
        metavar="CSV",
        help="on exit, write the robot's trajectory (for --trajectory)",
    )
    f = parser.add_argument_group("faults")
    f.add_argument("--faults", default="", metavar="SPEC", help="compact form, see below")
    f.add_argument("--junk-rate", type=float, help="probability of a junk line before a reply")
    f.add_argument("--drop-rate", type=float, help="probability a reply is dropped")
    f.add_argument("--truncate-rate", type=float, help="probability a reply is cut short")
    f.add_argument("--cut-last-rate", type=float,
                   help="probability a reply loses the end of its last number, line end kept "
                   "(500 arrives as 5)")  # fmt: skip
    f.add_argument("--banner-at", type=float, action="append", metavar="T",
                   help="reset and print the banner at simulated time T (repeatable)")  # fmt: skip
    f.add_argument("--banner-every", type=float, metavar="S", help="a reset banner every S s")
    f.add_argument("--vanish-after", type=float, metavar="S", help="the device vanishes after S s")
    f.add_argument("--reappear-after", type=float, metavar="S",
                   help="after vanishing, a new pty appears S s later")  # fmt: skip
    p = parser.add_argument_group("plotting and checking (no serving)")
    p.add_argument(
        "--plot",
        type=Path,
        nargs="?",
        const=PLOT_DEFAULT,
        metavar="OUT",
        help="draw the arena to OUT (PNG, SVG or PDF by suffix; without OUT: <arena name>.png "
        "in the current folder) and exit",
    )
    p.add_argument("--trajectory", type=Path, help="CSV trajectory (x,y or t,x,y,theta) to draw")
    p.add_argument("--pose", metavar="X,Y,DEG", help="draw the robot at this pose")
    p.add_argument("--list", action="store_true", help="list the shipped arenas and exit")
    p.add_argument("--check", action="store_true", help="validate the arena file and exit")


def fault_plan(args: argparse.Namespace) -> FaultPlan:
    """The fault plan of ``--faults`` and the single fault flags."""
    plan = FaultPlan.parse(args.faults or "")
    changes: dict[str, object] = {}
    for name in ("junk_rate", "drop_rate", "truncate_rate", "cut_last_rate", "banner_every",
                 "vanish_after", "reappear_after"):  # fmt: skip
        value = getattr(args, name)
        if value is not None:
            changes[name] = value
    if args.banner_at:
        changes["banner_at"] = tuple(args.banner_at)
    return dataclasses.replace(plan, **changes)  # type: ignore[arg-type]


def main(args: argparse.Namespace) -> int:
    if args.list:
        for name in shipped_arenas():
            arena = load_arena(name)
            print(f"{name}: {arena.description}")
        return 0
    try:
        arena = load_arena(args.arena)
        faults = fault_plan(args)
    except (ArenaError, ValueError) as exc:
        print(f"khepera-rt sim: {exc}", file=sys.stderr)
        return 2
    if args.check:
        print(f"{arena_path(args.arena)}: ok ({arena.n_segments} wall segments)")
        return 0
    if args.plot is not None:
        if args.plot is PLOT_DEFAULT:
            args.plot = plot_path(arena.name)
        return _plot(arena, args)
    problem = _serving_problem(args)
    if problem:
        print(f"khepera-rt sim: {problem}", file=sys.stderr)
        return 2
    if args.robots > 1:
        return _serve_shared(arena, args, faults)
    fw = make_firmware(arena, seed=args.seed, noise=not args.no_noise, faults=faults,
                       lockstep=args.lockstep)  # fmt: skip
    from khepera_rt.sim.pty import serve_pty

    stop = False
    wake_r, wake_w = os.pipe()

    def on_signal(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True
        os.write(wake_w, b"x")

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    announced = False
    parent = os.getppid()

    def orphaned() -> bool:
        # The parent died when we are re-parented (to init or a subreaper); getppid is cheap.
        return bool(args.exit_with_parent) and os.getppid() != parent

    def on_ready(path: str) -> None:
        nonlocal announced
        # The banner goes out before the path: whoever reads the path may go away at once
        # (a parent killed right after spawning us), and the banner must not be the write
        # that finds the pipe closed.
        log(f"serving arena {arena.name!r} seed {args.seed} on {path}"
            f" (faults: {faults.describe()})")  # fmt: skip
        if not announced:
            # nobody may read stdout any more: keep serving the robot's port regardless
            with contextlib.suppress(OSError):
                print(path, flush=True)
            announced = True

    def log(text: str) -> None:
        # A log line must never kill the simulated robot: with its reader gone (the parent
        # killed, stderr a closed pipe) the write fails with EPIPE, and the robot keeps going.
        with contextlib.suppress(OSError):
            print(f"khepera-rt sim: {text}", file=sys.stderr, flush=True)

    try:
        serve_pty(fw, baud=args.baud, link=args.link, on_ready=on_ready,
                  should_stop=lambda: stop or orphaned(), wakeup_fd=wake_r, log=log)  # fmt: skip
    finally:
        log(motion_summary(fw))
        if args.record is not None:
            from khepera_rt.sim.plot import write_trajectory

            write_trajectory(args.record, fw.robot.trajectory)
    return 0


def _serve_shared(arena: Arena, args: argparse.Namespace, faults: FaultPlan) -> int:
    """``--robots N``: N robots of one shared arena, each on its own pty, until a signal."""
    from khepera_rt.sim.shared import serve_shared, shared_firmwares

    try:
        fws = shared_firmwares(arena, args.robots, seed=args.seed, noise=not args.no_noise,
                               faults=faults)  # fmt: skip
    except ValueError as exc:
        print(f"khepera-rt sim: {exc}", file=sys.stderr)
        return 2
    stop = False
    # one wake-up pipe per robot's thread: a byte read by one thread wakes no other
    pipes = [os.pipe() for _ in fws]

    def on_signal(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True
        for _, w in pipes:
            with contextlib.suppress(OSError):
                os.write(w, b"x")

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    parent = os.getppid()

    def should_stop() -> bool:
        return stop or (bool(args.exit_with_parent) and os.getppid() != parent)

    def log(text: str) -> None:
        with contextlib.suppress(OSError):
            print(f"khepera-rt sim: {text}", file=sys.stderr, flush=True)

    def on_ready(paths: list[str]) -> None:
        log(f"serving {len(paths)} robots in one arena {arena.name!r} seed {args.seed}"
            f" (faults: {faults.describe()})")  # fmt: skip
        with contextlib.suppress(OSError):
            print("\n".join(paths), flush=True)

    try:
        links = None if args.link is None else [
            args.link.with_name(f"{args.link.name}-{k + 1}") for k in range(len(fws))
        ]
        serve_shared(fws, baud=args.baud, on_ready=on_ready, should_stop=should_stop,
                     wakeup_fds=[r for r, _ in pipes], log=log, links=links)  # fmt: skip
    finally:
        for k, fw in enumerate(fws):
            log(f"robot {k + 1}: {motion_summary(fw)}")
    return 0


def motion_summary(fw: SimulatedFirmware) -> str:
    """The line the simulator logs when it stops: how far the robot went since the last
    command that set its wheels (what a robot does on its own once its host is gone)."""
    since = fw.since_last_motion()
    if since is None:
        return "since the last motion command: no motion command"
    return (
        f"since the last motion command: command={since['command']} at={since['at']:.3f}s "
        f"elapsed={since['elapsed']:.3f}s wheels={since['wheels_mm']:.2f}mm "
        f"moved={since['moved_mm']:.2f}mm turned={since['turned_deg']:.1f}deg"
    )


def _serving_problem(args: argparse.Namespace) -> str:
    """What is wrong with the serving flags ("" if nothing), found before the pty opens:
    a bad ``--record`` path must not surface only at exit, after the whole run."""
    if args.robots < 1:
        return f"--robots must be >= 1, got {args.robots}"
    if args.robots > 1:
        # one clock for all the robots: lockstep's "D moves time on" has no meaning there;
        # one trajectory file holds one robot
        for flag, value in (("--lockstep", args.lockstep), ("--record", args.record)):
            if value is not None:
                return f"{flag} serves one robot: not with --robots {args.robots}"
    if args.baud is not None and args.baud <= 0:
        return f"--baud must be > 0, got {args.baud}"
    if args.lockstep is not None and not (math.isfinite(args.lockstep) and args.lockstep > 0):
        return f"--lockstep must be > 0 seconds (finite), got {args.lockstep}"
    if args.record is not None:
        parent = args.record.parent
        if args.record.is_dir():
            return f"--record {args.record}: is a folder"
        if not parent.is_dir():
            return f"--record {args.record}: no folder {parent}"
        if not os.access(parent, os.W_OK):
            return f"--record {args.record}: folder {parent} is not writable"
    return ""


def _plot(arena: object, args: argparse.Namespace) -> int:
    from khepera_rt.sim.plot import load_trajectory, plot_arena

    trajectory = None
    pose = None
    try:
        if args.trajectory is not None:
            trajectory = load_trajectory(args.trajectory)
        if args.pose:
            x, y, deg = (float(v) for v in args.pose.split(","))
            pose = (x, y, math.radians(deg))
    except (OSError, ValueError) as exc:
        print(f"khepera-rt sim: {exc}", file=sys.stderr)
        return 2
    from matplotlib.backend_bases import FigureCanvasBase

    formats = FigureCanvasBase.get_supported_filetypes()
    suffix = args.plot.suffix.lstrip(".").lower()
    if suffix and suffix not in formats:  # no suffix: matplotlib's default format
        print(
            f"khepera-rt sim: --plot {args.plot}: unknown image format {suffix!r} "
            f"(one of: {', '.join(sorted(formats))})",
            file=sys.stderr,
        )
        return 2
    try:
        out = plot_arena(arena, args.plot, trajectory=trajectory, pose=pose)  # type: ignore[arg-type]
    except OSError as exc:
        print(f"khepera-rt sim: --plot {args.plot}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(out)
    return 0
