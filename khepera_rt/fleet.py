"""``khepera-rt fleet``: N simulated robots on one zenoh router, with the services.

Starts, in this order, each as its own process with its output in ``--dir``: the router
(``khepera-rt router``), the checkpoint service, the monitor's recorder and the dashboard (as
``--services`` asks), then N ``khepera-rt serve`` with robot ids ``khepera-01``,
``khepera-02``, ..., every one a zenoh client of the router (``zenoh-client.json5`` in the
folder), so the keys are ``khepera/<id>/...``.  ``fleet.json`` in the folder lists every
process, its pid and log, and the command that restarts one robot alone.

**The simulator: by default one ``khepera-rt sim`` process per robot** (:class:`PerRobotSim`),
the one each serve starts by itself behind its own pty, so every robot is alone in its own
copy of the arena and the robots do not see each other.  With ``--shared-arena``
(:class:`SharedArenaSim`) one ``khepera-rt sim --robots N`` holds them all in one arena, where
each sees the others on its IR sensors and stops at their bodies, and each serve drives its
own pty of it (``serve --sim-port``).

A robot whose serve dies (kill -9) is reported and the others go on; restart it alone with
the command the report prints (``... --resume zenoh``: it continues from the checkpoint
service).  A router that dies is started again on the same endpoint, and the robots publish
again once they reconnect; their ticks never wait for the bus.

Ctrl-C (or SIGTERM, SIGHUP) stops the robots first (each stops its motors and waits for the
acknowledgement), then the services, then the router, and prints one line per robot.  The exit
status is 0 only if every robot's motors were stopped and acknowledged.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import re
import shlex
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from khepera_rt import router as router_mod

SERVICES = ("checkpoint", "monitor", "dashboard")
MAX_ROBOTS = 999
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
READY_TIMEOUT_S = 30.0
"""Longest wait for the router or the checkpoint service to say it is ready, seconds."""
STOP_GRACE_S = 20.0
"""How long a serve may take to stop its motors and exit before it is killed, seconds."""
ROUTER_RESTARTS = 3
"""Router restarts within one fleet run before the fleet gives up on it and stops."""
ONE_PROCESS_EACH_UP_TO = 10
LOOP_SIZE = 10
"""The default process layout, from bench_fleet.py on 2 cores: up to 10 robots a process each
(isolation: a kill -9 takes one robot down) held the tick as well as 10 on one loop; at 50,
over three runs, a process each had a p99 median of 3.0-16.9 ms and missed up to 39 ticks,
10 a loop 0.62-3.49 ms and none (README, "A fleet, measured")."""
LOOPBACK = ("127.0.0.1", "localhost", "[::1]")
_POLL_S = 0.2
_TCP = re.compile(r"^tcp/(?P<host>[^:/]+|\[[0-9a-fA-F:]+\]):(?P<port>\d{1,5})$")


class FleetError(RuntimeError):
    """The fleet cannot start as asked; says which flag or process and why."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``khepera-rt fleet``."""
    parser.description = (
        "N simulated robots on one zenoh router, with the services.  By default every robot "
        "has its own simulator process and is alone in its own copy of the arena; "
        "--shared-arena puts them all in one arena, where they see each other."
    )
    parser.add_argument("--robots", type=int, required=True, metavar="N", help="robots (1-999)")
    parser.add_argument(
        "--arena", default="default", metavar="NAME|FILE", help="every robot's arena"
    )
    parser.add_argument("--steps", type=int, metavar="S", help="each robot stops after S ticks")
    parser.add_argument(
        "--dir",
        metavar="DIR",
        help="folder for the logs, summaries, checkpoints and records (default: a new one "
        "under the temporary folder, printed at start)",
    )
    parser.add_argument(
        "--endpoint",
        default=router_mod.DEFAULT_ENDPOINT,
        metavar="tcp/HOST:PORT",
        help=f"where the router listens (default {router_mod.DEFAULT_ENDPOINT}, where "
        "khepera-rt monitor and dashboard look without flags)",
    )
    parser.add_argument(
        "--services",
        default="checkpoint",
        metavar="LIST",
        help="comma-separated, of checkpoint, monitor (a headless recorder, DIR/record.jsonl), "
        "dashboard; or none (default: checkpoint)",
    )
    parser.add_argument(
        "--dashboard-listen", default="127.0.0.1:8080", metavar="HOST:PORT",
        help="the dashboard's web page (default 127.0.0.1:8080)",
    )  # fmt: skip
    parser.add_argument(
        "--per-process", type=int, metavar="K",
        help="robots a process runs, their serves on one asyncio loop (default: 1 up to "
        f"{ONE_PROCESS_EACH_UP_TO} robots, a process per robot; {LOOP_SIZE} beyond, which held "
        "50 robots on 2 cores better than a process each: README, 'A fleet, measured')",
    )  # fmt: skip
    parser.add_argument(
        "--start-interval", type=float, default=0.1, metavar="S",
        help="seconds between two robots' starts (default 0.1), so that many starting at "
        "once do not starve the ones already ticking",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, metavar="N", help="robot i gets seed N+i")
    parser.add_argument(
        "--shared-arena", action="store_true",
        help="all the robots in one arena, where they see each other and collide (one "
        "khepera-rt sim --robots N process); default: each robot alone in its own arena",
    )  # fmt: skip
    parser.add_argument("--config", metavar="FILE", help="every serve's TOML config")
    parser.add_argument(
        "--set", metavar="FIELD=VALUE", action="append", default=[],
        help="a config override for every serve, as serve takes it (repeatable)",
    )  # fmt: skip


def robot_ids(n: int) -> list[str]:
    """``khepera-01`` ... (three digits from 100 robots on)."""
    width = max(2, len(str(n)))
    return [f"khepera-{i:0{width}d}" for i in range(1, n + 1)]


def parse_services(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    if names == ["none"]:
        return []
    bad = [s for s in names if s not in SERVICES]
    if bad or not names:
        raise FleetError(
            f"--services: {', '.join(bad) or repr(text)} is not one of {', '.join(SERVICES)} "
            "(comma-separated), or none"
        )
    return [s for s in SERVICES if s in names]


class PerRobotSim:
    """Today's simulator layout: each serve starts its own ``khepera-rt sim`` behind its own
    pty (serve's default without ``--port``), so each robot is alone in its copy of the arena.

    The seam for one shared arena: a layout whose :meth:`start` runs one multi-robot
    simulator and whose :meth:`serve_args` hands each serve its own pty.
    """

    description = "one khepera-rt sim process per robot, each robot alone in its own arena"

    def __init__(self, arena: str) -> None:
        self.arena = arena

    def start(self, ids: list[str], folder: Path) -> None:
        """Nothing to start: each serve starts its simulator."""

    def serve_args(self, robot_id: str) -> list[str]:
        return ["--arena", self.arena]

    def stop(self) -> None:
        """Nothing to stop: each serve stops its simulator last."""


class SharedArenaSim:
    """``--shared-arena``: one ``khepera-rt sim --robots N`` process for all the robots, in one
    arena where they see each other and collide; each serve drives its own pty of it
    (``serve --sim-port``, linked at ``DIR/ptys/<id>`` so a restarted serve finds it again).

    Started before the serves and stopped after them (their last ``D,0,0`` goes through it);
    its log is ``DIR/sim.log``.
    """

    description = "one khepera-rt sim process, every robot in one shared arena"

    def __init__(self, arena: str, seed: int | None, ids: list[str], folder: Path) -> None:
        self.arena = arena
        self.seed = 0 if seed is None else seed
        self.ids = ids
        self.links = folder / "ptys"
        self.proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    def link(self, robot_id: str) -> Path:
        return self.links / robot_id

    def start(self, ids: list[str], folder: Path) -> None:
        from khepera_rt.sim.pty import spawn_shared_sim_process

        self.links.mkdir(parents=True, exist_ok=True)
        self._log = (folder / "sim.log").open("ab")
        try:
            self.proc, _paths = spawn_shared_sim_process(
                len(ids), "--arena", self.arena, "--seed", str(self.seed),
                "--link", str(self.links / "robot"), "--exit-with-parent",
                stderr=self._log, new_session=True,
            )  # fmt: skip
        except RuntimeError as exc:
            raise FleetError(f"the shared simulator: {exc} (log: {folder / 'sim.log'})") from None
        # the simulator links robot k at ptys/robot-k; each serve knows its robot by its id
        for k, robot_id in enumerate(ids, start=1):
            link = self.link(robot_id)
            link.unlink(missing_ok=True)
            link.symlink_to(self.links / f"robot-{k}")

    def serve_args(self, robot_id: str) -> list[str]:
        return ["--arena", self.arena, "--sim-port", str(self.link(robot_id))]

    def stop(self) -> None:
        from khepera_rt.sim.pty import stop_sim_process

        if self.proc is not None:
            stop_sim_process(self.proc)
        if self._log is not None:
            self._log.close()


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the fleet dies, however it dies (Linux
    PR_SET_PDEATHSIG), so a killed fleet leaves no robot running (serve stops its motors
    on SIGTERM)."""
    with contextlib.suppress(Exception):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # 1: PR_SET_PDEATHSIG


@dataclass(eq=False)
class Proc:
    """One process of the fleet."""

    name: str
    argv: list[str]
    log: Path
    popen: subprocess.Popen[bytes] | None = None
    module: str = "khepera_rt.cli"
    _out: IO[bytes] | None = field(default=None, repr=False)

    def start(self) -> None:
        self._out = self.log.open("ab")
        self.popen = subprocess.Popen(
            [sys.executable, "-m", self.module, *self.argv],
            stdin=subprocess.DEVNULL, stdout=self._out, stderr=subprocess.STDOUT,
            start_new_session=True,  # a terminal's Ctrl-C reaches the fleet only: it orders
            preexec_fn=_die_with_parent,  # the stop (robots first, the router last)
        )  # fmt: skip

    @property
    def pid(self) -> int | None:
        return None if self.popen is None else self.popen.pid

    def running(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def returncode(self) -> int | None:
        return None if self.popen is None else self.popen.poll()

    def text(self) -> str:
        try:
            return self.log.read_text(errors="replace")
        except OSError:
            return ""

    def stop(self, sig: int, grace: float) -> int | None:
        """Send ``sig``; kill after ``grace`` s; return the exit status."""
        if self.popen is None:
            return None
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.popen.send_signal(sig)
        try:
            self.popen.wait(grace)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait(5)
        if self._out is not None:
            self._out.close()
        return self.popen.returncode


def describe_exit(status: int | None) -> str:
    if status is None:
        return "still running"
    if status < 0:
        with contextlib.suppress(ValueError):
            return f"killed by {signal.Signals(-status).name}"
        return f"killed by signal {-status}"
    return f"exit status {status}"


class Fleet:
    """The processes of one ``khepera-rt fleet`` run, started and stopped in order."""

    def __init__(self, args: argparse.Namespace, folder: Path) -> None:
        self.args = args
        self.folder = folder
        self.services = parse_services(args.services)
        self.ids = robot_ids(args.robots)
        self.sim: PerRobotSim | SharedArenaSim = (
            SharedArenaSim(args.arena, args.seed, self.ids, folder)
            if args.shared_arena
            else PerRobotSim(args.arena)
        )
        self.client_file = folder / "zenoh-client.json5"
        self.checkpoints = folder / "checkpoints"
        self.router = Proc("router", ["router", "--listen", args.endpoint], folder / "router.log")
        self.service_procs: list[Proc] = []
        self.robots: dict[str, Proc] = {}
        """Each robot's process: its own serve, or a worker running several (--per-process)."""
        self.reported: set[str] = set()
        self.router_restarts = 0
        if args.per_process is None:
            args.per_process = 1 if args.robots <= ONE_PROCESS_EACH_UP_TO else LOOP_SIZE

    # --- the command lines -------------------------------------------------------------

    def serve_argv(self, index: int, robot_id: str, *, resume: bool = False) -> list[str]:
        a = self.args
        argv = ["serve", "--zenoh-config", str(self.client_file), "--robot-id", robot_id,
                *self.sim.serve_args(robot_id), "--status", "lines"]  # fmt: skip
        if a.config:
            argv += ["--config", a.config]
        for text in a.set:
            argv += ["--set", text]
        if a.seed is not None and not resume:
            argv += ["--seed", str(a.seed + index)]
        if resume:
            return [*argv, "--resume", "zenoh"]
        argv += ["--summary", str(self.summary_path(robot_id))]
        if a.steps is not None:
            argv += ["--steps", str(a.steps)]
        return argv

    def summary_path(self, robot_id: str) -> Path:
        return self.folder / f"{robot_id}.summary.json"

    def service_argv(self, name: str) -> list[str]:
        bus = ["--zenoh-config", str(self.client_file)]
        if name == "checkpoint":
            return ["checkpoint", *bus, "--dir", str(self.checkpoints)]
        if name == "monitor":
            return ["monitor", *bus, "--headless", "--record", str(self.folder / "record.jsonl")]
        return ["dashboard", *bus, "--listen", self.args.dashboard_listen]

    def restart_command(self, index: int, robot_id: str) -> str:
        argv = self.serve_argv(index, robot_id, resume="checkpoint" in self.services)
        return shlex.join(["khepera-rt", *argv])

    # --- checks, before anything starts ---------------------------------------------------

    def check(self) -> None:
        """Refuse what cannot work, naming the flag: the counts, the endpoint, the services,
        and every serve's command line exactly as serve would refuse it."""
        a = self.args
        if not 1 <= a.robots <= MAX_ROBOTS:
            raise FleetError(f"--robots: must be 1 to {MAX_ROBOTS}, got {a.robots}")
        if not 1 <= a.per_process <= MAX_ROBOTS:
            raise FleetError(f"--per-process: must be 1 to {MAX_ROBOTS}, got {a.per_process}")
        if not 0 <= a.start_interval <= 60:
            raise FleetError(f"--start-interval: must be 0 to 60 s, got {a.start_interval:g}")
        if a.steps is not None and a.steps < 1:
            raise FleetError(f"--steps: must be at least 1, got {a.steps}")
        m = _TCP.match(a.endpoint)
        if m is None or not 0 < int(m["port"]) < 65536:
            raise FleetError(
                f"--endpoint: {a.endpoint!r} is not tcp/HOST:PORT (e.g. tcp/127.0.0.1:7447)"
            )
        if m["host"] not in LOOPBACK:
            raise FleetError(
                f"--endpoint: {m['host']} is not loopback: the fleet's router has no access "
                "control, so anyone who reaches it could publish as any robot; it listens on "
                "127.0.0.1 (or localhost, [::1]) only. For several hosts see deploy/README.md, "
                "'A fleet of real robots' (a secured router)"
            )
        if "dashboard" in self.services:
            host, _, port = a.dashboard_listen.rpartition(":")
            if not host or not port.isdigit():
                raise FleetError(f"--dashboard-listen: {a.dashboard_listen!r} is not HOST:PORT")
        self.write_client_file()
        from khepera_rt import serve
        from khepera_rt.config import ConfigError

        parser = argparse.ArgumentParser(prog="khepera-rt serve")
        serve.add_arguments(parser)
        # the first robot's command line: the others differ by the robot id and the seed
        args = parser.parse_args(self.serve_argv(0, self.ids[0])[1:])
        try:
            serve.check_usage(args, serve.build_config(args))
        except (ConfigError, serve.UsageError) as exc:
            raise FleetError(f"serve: {exc}") from None

    def write_client_file(self) -> None:
        self.client_file.write_text(
            "// written by khepera-rt fleet: a client of the fleet's router\n"
            + json.dumps(router_mod.client_config(self.args.endpoint), indent=2)
            + "\n",
            encoding="utf-8",
        )

    # --- start, watch, stop ---------------------------------------------------------------

    def start(self, stopping: Any) -> None:
        self.start_router()
        for name in self.services:
            proc = Proc(name, self.service_argv(name), self.folder / f"{name}.log")
            proc.start()
            self.service_procs.append(proc)
            if name == "checkpoint":
                self.wait_for(proc, "ready", stopping)
            elif name == "dashboard":
                self.wait_for(proc, "http://", stopping)
        self.sim.start(self.ids, self.folder)
        per = self.args.per_process
        for first in range(0, len(self.ids), per):
            if stopping():
                return
            ids = self.ids[first : first + per]
            if per == 1:
                argv = self.serve_argv(first, ids[0])
                proc = Proc(ids[0], argv, self.folder / f"{ids[0]}.log")
            else:  # several serves on one loop: their status lines off, their summaries kept
                argvs = [self.serve_argv(first + i, rid) for i, rid in enumerate(ids)]
                argvs = [[a if a != "lines" else "off" for a in argv] for argv in argvs]
                name = f"worker-{first // per + 1:02d}"
                proc = Proc(name, ["--worker", json.dumps(argvs)], self.folder / f"{name}.log",
                            module="khepera_rt.fleet")  # fmt: skip
            if first:
                time.sleep(self.args.start_interval)
            proc.start()
            self.robots.update(dict.fromkeys(ids, proc))
        self.write_manifest()

    def start_router(self) -> None:
        self.router.start()
        try:
            self.wait_for(self.router, "router ready", lambda: False)
        except FleetError as exc:
            raise FleetError(f"{exc}; the fleet's router listens where --endpoint says") from None

    def wait_for(self, proc: Proc, text: str, stopping: Any) -> None:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while text not in proc.text():
            if not proc.running():
                raise FleetError(
                    f"the {proc.name} exited ({describe_exit(proc.returncode())}) before it was "
                    f"ready: {_last_line(proc.text())} (log: {proc.log})"
                )
            if stopping():
                return
            if time.monotonic() > deadline:
                raise FleetError(
                    f"the {proc.name} did not say {text!r} within {READY_TIMEOUT_S:g} s "
                    f"(log: {proc.log})"
                )
            time.sleep(0.05)

    def write_manifest(self) -> None:
        manifest = {
            "endpoint": self.args.endpoint,
            "zenoh_config": str(self.client_file),
            "simulator": self.sim.description,
            "router": {"pid": self.router.pid, "log": str(self.router.log)},
            "services": {p.name: {"pid": p.pid, "log": str(p.log)} for p in self.service_procs},
            "robots": {
                rid: {
                    "pid": p.pid,
                    "process": p.name,
                    "log": str(p.log),
                    "summary": str(self.summary_path(rid)),
                    "restart": self.restart_command(i, rid),
                }
                for i, (rid, p) in enumerate(self.robots.items())
            },
        }
        path = self.folder / "fleet.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
        tmp.replace(path)

    def watch(self, stopping: Any, say: Any) -> None:
        """Until every robot has exited or a stop signal: report a robot that died, start a
        router that died again."""
        while not stopping():
            for index, (robot_id, proc) in enumerate(self.robots.items()):
                status = proc.returncode()
                if status is None or robot_id in self.reported:
                    continue
                self.reported.add(robot_id)
                if status == 0 and self.summary_path(robot_id).exists():
                    continue  # its steps are done
                say(
                    f"{robot_id}: serve stopped ({describe_exit(status)}); the other robots go "
                    f"on. Restart it alone with: {self.restart_command(index, robot_id)}"
                )
            if all(p.returncode() is not None for p in self.robots.values()):
                return
            if not self.router.running():
                if self.router_restarts >= ROUTER_RESTARTS:
                    say(f"the router stopped {ROUTER_RESTARTS + 1} times; stopping the fleet")
                    return
                self.router_restarts += 1
                say(
                    f"the router stopped ({describe_exit(self.router.returncode())}); starting "
                    f"it again on {self.args.endpoint} (the robots keep ticking meanwhile)"
                )
                self.router.stop(signal.SIGTERM, 1)
                try:
                    self.start_router()
                except FleetError as exc:
                    say(str(exc))
                    return
                self.write_manifest()
            time.sleep(_POLL_S)

    def stop(self) -> None:
        """The robots (motors stopped and acknowledged), then the simulators, the services,
        and the router last: serve's last snapshot and stop event go out through it."""
        procs = list(dict.fromkeys(self.robots.values()))  # a worker once, in order
        for proc in procs:
            if proc.running() and proc.popen is not None:
                with contextlib.suppress(ProcessLookupError):
                    proc.popen.send_signal(signal.SIGINT)
        for proc in procs:
            proc.stop(signal.SIGINT, STOP_GRACE_S)
        self.sim.stop()
        for proc in reversed(self.service_procs):
            proc.stop(signal.SIGTERM, 10)
        self.router.stop(signal.SIGTERM, 10)

    def report(self) -> tuple[list[str], bool]:
        """One line per robot, and whether every robot's motors were stopped and acknowledged."""
        from khepera_rt import checkpoint

        stored: dict[str, int] = {}
        for path in self.checkpoints.glob("*" + checkpoint.SUFFIX):
            name = checkpoint.CheckpointName.parse(path.name)
            if name is not None:
                stored[name.robot_id] = stored.get(name.robot_id, 0) + 1
        lines = []
        all_stopped = bool(self.robots)
        for robot_id in self.ids:
            proc = self.robots.get(robot_id)
            if proc is None:
                lines.append(f"{robot_id}: not started")
                all_stopped = False
                continue
            ckpt = (
                f", {stored.get(robot_id, 0)} checkpoints stored"
                if "checkpoint" in self.services
                else ""
            )
            try:
                s = json.loads(self.summary_path(robot_id).read_text(encoding="utf-8"))
            except (OSError, ValueError):
                if proc.returncode() == 2 and proc.module == "khepera_rt.cli":
                    lines.append(f"{robot_id}: did not start: {_last_line(proc.text())}")
                    all_stopped = False
                    continue
                lines.append(
                    f"{robot_id}: serve {describe_exit(proc.returncode())} before its summary: "
                    f"no acknowledgement of its motors stopped{ckpt} (log: {proc.log})"
                )
                all_stopped = False
                continue
            stopped = bool(s.get("motors_stopped"))
            motors = "motors stopped and acknowledged" if stopped else "motors NOT acknowledged"
            all_stopped = all_stopped and stopped
            lines.append(
                f"{robot_id}: {s['steps']} steps, {s['goals']} goals, "
                f"{s['parted_states']} parted states, tick lateness p99 "
                f"{s['lateness_p99_s'] * 1e3:.2f} ms, {s['missed_ticks']} missed ticks, "
                f"{motors}{ckpt} ({s['stop_reason']})"
            )
        return lines, all_stopped


def _last_line(text: str) -> str:
    lines = [line for line in text.splitlines() if line.strip()]
    return lines[-1] if lines else "no output"


def run_worker(argvs: list[list[str]]) -> int:
    """``python -m khepera_rt.fleet --worker JSON``: the serves of ``argvs`` (each a
    ``serve ...`` command line) on one asyncio loop; a stop signal stops them all, each stopping
    its motors.  The exit status is the worst of theirs."""
    import asyncio
    import logging

    from khepera_rt import serve

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")  # fmt: skip
    parser = argparse.ArgumentParser(prog="khepera-rt serve")
    serve.add_arguments(parser)
    jobs = []
    for argv in argvs:
        ns = parser.parse_args(argv[1:])
        jobs.append((ns.robot_id, serve.build_config(ns), ns))

    async def run_all() -> list[Any]:
        loop = asyncio.get_running_loop()
        stoppers: list[Any] = []
        said: list[str] = []

        def stop_all(name: str) -> None:
            said.append(name)
            for stop in stoppers:
                stop(name)

        for sig in serve.STOP_SIGNALS:
            loop.add_signal_handler(sig, stop_all, sig.name)

        async def one(config: Any, ns: argparse.Namespace) -> int:
            mine: list[Any] = []
            task = asyncio.ensure_future(serve.serve(config, ns, mine))
            await asyncio.sleep(0)  # serve has appended its stop callback
            stoppers.extend(mine)
            for name in said:  # a signal that came before this serve was started
                for stop in mine:
                    stop(name)
            return await task

        return await asyncio.gather(*(one(c, ns) for _, c, ns in jobs), return_exceptions=True)

    status = 0
    for (robot_id, _, _), result in zip(jobs, asyncio.run(run_all()), strict=True):
        if isinstance(result, BaseException):
            print(f"khepera-rt serve {robot_id}: {result}", file=sys.stderr, flush=True)
            status = max(status, 2 if isinstance(result, serve.StartError) else 1)
        else:
            status = max(status, int(result))
    return status


def main(args: argparse.Namespace) -> int:
    """``khepera-rt fleet``."""
    stop_reason: list[str] = []

    def on_signal(signum: int, frame: object) -> None:
        if not stop_reason:
            stop_reason.append(signal.Signals(signum).name)

    def say(text: str) -> None:
        with contextlib.suppress(OSError):
            print(f"khepera-rt fleet: {text}", flush=True)

    folder = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="khepera-fleet-"))
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fleet = Fleet(args, folder)
        fleet.check()
    except (FleetError, OSError) as exc:
        print(f"khepera-rt fleet: {exc}", file=sys.stderr)
        return 2
    previous = {sig: signal.signal(sig, on_signal) for sig in STOP_SIGNALS}
    try:
        say(
            f"{args.robots} robots ({fleet.ids[0]}...{fleet.ids[-1]}) on the router at "
            f"{args.endpoint}; simulator: {fleet.sim.description}; services: "
            f"{', '.join(fleet.services) or 'none'}; folder {folder}"
        )
        try:
            fleet.start(lambda: bool(stop_reason))
        except FleetError as exc:
            say(str(exc))
            stop_reason.append("start failed")
        else:
            hints = [f"watch: khepera-rt monitor --zenoh-config {fleet.client_file}"]
            if "dashboard" in fleet.services:
                url = re.search(r"https?://\S+", fleet.service_procs[-1].text())
                hints.append(f"dashboard: {url[0] if url else 'see ' + str(fleet.folder)}")
            say("; ".join(hints) + "; Ctrl-C stops every robot")
            fleet.watch(lambda: bool(stop_reason), say)
    finally:
        fleet.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    lines, all_stopped = fleet.report()
    with contextlib.suppress(OSError):
        for line in lines:
            print(line)
        print(
            f"fleet stopped ({stop_reason[0] if stop_reason else 'every robot done'}): "
            f"{sum(1 for line in lines if 'motors stopped and acknowledged' in line)} of "
            f"{len(lines)} robots' motors stopped and acknowledged; folder {folder}",
            flush=True,
        )
    if not fleet.robots:
        return 2  # nothing was started: the line above says why
    return 0 if all_stopped and "start failed" not in stop_reason else 1


if __name__ == "__main__":
    if sys.argv[1:2] != ["--worker"] or len(sys.argv) != 3:
        sys.exit("usage: python -m khepera_rt.fleet --worker JSON (started by khepera-rt fleet)")
    sys.exit(run_worker(json.loads(sys.argv[2])))
