"""Benchmark: N simulated robots on one zenoh router on this host (issue 13 items 2 and 5).

Every robot is a real ``khepera-rt serve`` with its own ``khepera-rt sim`` process behind its
own pty (the fleet's simulator layout today), ticking every 0.1 s through the async serial
path and publishing sensors and state every tick, a client of one ``khepera-rt router``.  A
subscriber (this process, a client of the router) takes every ``state`` and ``sensors``
message.  Once every robot publishes, a window of ``--seconds`` is measured:

* per-robot tick lateness p99 (from every state message of the window) and missed ticks;
* CPU (% of one core) and memory (RSS) per robot: its serve, its simulator; the router's;
* messages a second through the router (received by the subscriber).

Two process layouts (``--layout``):

* ``process``: ``khepera-rt fleet --robots N --services none``: a process per robot;
* ``loop``: the same with ``--per-process K``: K robots in each process, their K ``serve``
  coroutines on one asyncio loop (each still its own zenoh session and simulator process).

``--outage S`` instead runs ``--robots`` robots (default 4), kills the router with SIGKILL for
S seconds, starts it again, and prints what the robots did meanwhile: ticks run during the
outage (the step gap the subscriber sees), missed ticks and lateness over the whole run (the
serves' own summaries), and how long after the router was back each robot's messages arrived.

Not a test: it asserts nothing.  Figures depend on the load; print the machine beside them.

    .venv/bin/python tests/benchmarks/bench_fleet.py --robots 10,50,100 --layout both
    .venv/bin/python tests/benchmarks/bench_fleet.py --outage 3
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zenoh
from _machine import cpu_model

from khepera_rt import router as router_mod

KHEPERA_RT = [sys.executable, "-m", "khepera_rt.cli"]
CLK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def machine() -> str:
    return (
        f"machine: {cpu_model()}, {os.cpu_count()} cores (shared with two other engineers' "
        f"work), load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}, "
        f"Python {platform.python_version()}, {time.strftime('%Y-%m-%d %H:%M')}"
    )


# --- /proc ---------------------------------------------------------------------------------


def cpu_seconds(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / CLK  # utime, stime (all threads)


def rss_mb(pid: int) -> float:
    try:
        return int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * PAGE / 1e6
    except OSError:
        return 0.0


def children(pid: int) -> list[int]:
    """Children of every thread of ``pid`` (serve starts its simulator from a worker thread)."""
    found = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return found


# --- the subscriber ------------------------------------------------------------------------


class Listener:
    """Every state and sensors message, per robot, from the moment :meth:`window` opens."""

    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(
            zenoh.Config.from_json5(json.dumps(router_mod.client_config(endpoint)))
        )
        self.lock = threading.Lock()
        self.seen: dict[str, int] = {}
        self.steps: dict[str, list[int]] = {}
        self.arrivals: dict[str, list[float]] = {}
        self.late: dict[str, list[float]] = {}
        self.missed: dict[str, list[int]] = {}
        self.messages = 0
        self.recording = False
        decode = msgspec.msgpack.Decoder()

        def on_state(sample: zenoh.Sample) -> None:
            d = decode.decode(sample.payload.to_bytes())
            rid = d["robot_id"]
            with self.lock:
                self.messages += 1
                self.seen[rid] = d["step"]
                self.steps.setdefault(rid, []).append(d["step"])
                self.arrivals.setdefault(rid, []).append(time.monotonic())
                if self.recording:
                    self.late.setdefault(rid, []).append(d["lateness"])
                    self.missed.setdefault(rid, []).append(d["missed_ticks"])

        def on_other(sample: zenoh.Sample) -> None:
            with self.lock:
                self.messages += 1

        self.subs = [
            self.session.declare_subscriber("khepera/*/state", on_state),
            self.session.declare_subscriber("khepera/*/sensors", on_other),
            self.session.declare_subscriber("khepera/*/events", on_other),
        ]

    def window(self) -> None:
        with self.lock:
            self.late.clear()
            self.missed.clear()
            self.messages = 0
            self.recording = True

    def close(self) -> None:
        self.session.close()


def wait_all(listener: Listener, n: int, timeout: float, procs: list[Any]) -> float:
    """Until all ``n`` robots publish, or ``timeout`` s (then the ones that do are measured)."""
    start = time.monotonic()
    while len(listener.seen) < n and time.monotonic() - start < timeout:
        if any(p.poll() is not None for p in procs):
            raise SystemExit(f"a process exited: {[p.args for p in procs if p.poll() is not None]}")
        time.sleep(0.2)
    return time.monotonic() - start


# --- layouts -------------------------------------------------------------------------------


def serve_argv(robot_id: str, client: Path, arena: str, seed: int) -> list[str]:
    return ["serve", "--zenoh-config", str(client), "--robot-id", robot_id, "--arena", arena,
            "--status", "off", "--seed", str(seed)]  # fmt: skip


def start_fleet(
    n: int, per: int, folder: Path, endpoint: str, args: argparse.Namespace
) -> tuple[list[Any], dict[str, Any]]:
    """``khepera-rt fleet --robots n --per-process per``; its processes' pids once started."""
    log = folder.parent / f"fleet-{n}.log"
    fleet = subprocess.Popen(
        [*KHEPERA_RT, "fleet", "--robots", str(n), "--dir", str(folder), "--endpoint", endpoint,
         "--services", "none", "--arena", args.arena, "--seed", "1", "--per-process", str(per),
         "--start-interval", str(args.start_interval)],
        stdout=log.open("wb"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    deadline = time.monotonic() + 600
    while not (folder / "fleet.json").exists():
        if fleet.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"the fleet did not start: {log.read_text()}")
        time.sleep(0.2)
    manifest = json.loads((folder / "fleet.json").read_text())
    pids = {
        "router": [manifest["router"]["pid"]],
        "serve": sorted({r["pid"] for r in manifest["robots"].values()}),
    }
    return [fleet], pids


def measure(args: argparse.Namespace, n: int, layout: str) -> dict[str, Any]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    folder = Path(tempfile.mkdtemp(prefix=f"bench-fleet-{layout}-{n}-")) / "fleet"
    per = 1 if layout == "process" else args.per_process
    procs, pids = start_fleet(n, per, folder, endpoint, args)
    listener = Listener(endpoint)
    result: dict[str, Any] = {"robots": n, "layout": f"{per} robot(s) a process"}
    try:
        result["startup_s"] = round(wait_all(listener, n, args.startup, procs), 1)
        time.sleep(args.settle)
        sims = [c for p in pids["serve"] for c in children(p)]
        groups = {"serve": pids["serve"], "sim": sims, "router": pids["router"]}
        cpu0 = {g: sum(cpu_seconds(p) for p in ps) for g, ps in groups.items()}
        load0 = os.getloadavg()[0]
        t0 = time.monotonic()
        listener.window()
        time.sleep(args.seconds)
        with listener.lock:
            listener.recording = False
            late = {r: list(v) for r, v in listener.late.items()}
            missed = {r: v[-1] - v[0] for r, v in listener.missed.items() if v}
            messages = listener.messages
        t1 = time.monotonic()
        cpu1 = {g: sum(cpu_seconds(p) for p in ps) for g, ps in groups.items()}
        rss = {g: sum(rss_mb(p) for p in ps) for g, ps in groups.items()}
        span = t1 - t0
        p99 = {r: float(np.percentile(v, 99)) for r, v in late.items() if v}
        result.update(
            seconds=round(span, 1),
            load_average=round((load0 + os.getloadavg()[0]) / 2, 2),
            robots_heard=len(p99),
            robots_not_started=n - len(listener.seen),
            ticks_per_robot=round(float(np.mean([len(v) for v in late.values()])), 1),
            p99_ms_median=round(float(np.median(list(p99.values()))) * 1e3, 2),
            p99_ms_worst=round(max(p99.values()) * 1e3, 2),
            robots_p99_over_5ms=sum(1 for v in p99.values() if v > 0.005),
            missed_total=int(sum(missed.values())),
            robots_missing_ticks=sum(1 for v in missed.values() if v),
            messages_per_s=round(messages / span),
            cpu_pct_per_robot_serve=round(100 * (cpu1["serve"] - cpu0["serve"]) / span / n, 2),
            cpu_pct_per_robot_sim=round(100 * (cpu1["sim"] - cpu0["sim"]) / span / n, 2),
            cpu_pct_router=round(100 * (cpu1["router"] - cpu0["router"]) / span, 1),
            rss_mb_per_robot_serve=round(rss["serve"] / n, 1),
            rss_mb_per_robot_sim=round(rss["sim"] / n, 1),
            rss_mb_router=round(rss["router"], 1),
        )
    finally:
        listener.close()
        stop_all(procs)
    summaries = [json.loads(p.read_text()) for p in folder.glob("*.summary.json")]
    result["motors_acknowledged"] = f"{sum(1 for s in summaries if s.get('motors_stopped'))} of {n}"
    return result


def stop_all(procs: list[Any]) -> None:
    """Ctrl-C to the fleet: it stops the robots (motors acknowledged), then its router."""
    for p in procs:
        p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(300)
        except subprocess.TimeoutExpired:
            p.kill()


# --- the router outage ---------------------------------------------------------------------


def outage(args: argparse.Namespace) -> None:
    n = int(args.robots.split(",")[0]) if args.robots != "10,50,100" else 4
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    folder = Path(tempfile.mkdtemp(prefix="bench-fleet-outage-"))
    client = folder / "zenoh-client.json5"
    client.write_text(json.dumps(router_mod.client_config(endpoint)))

    def start_router() -> subprocess.Popen[bytes]:
        while True:
            log = folder / "router.log"
            proc = subprocess.Popen([*KHEPERA_RT, "router", "--listen", endpoint],
                                    stdout=log.open("wb"), stderr=subprocess.STDOUT)  # fmt: skip
            while proc.poll() is None and "router ready" not in log.read_text():
                time.sleep(0.01)
            if proc.poll() is None:
                return proc
            time.sleep(0.1)

    router = start_router()
    ids = [f"khepera-{i:02d}" for i in range(1, n + 1)]
    serves = [
        subprocess.Popen([*KHEPERA_RT, *serve_argv(rid, client, args.arena, i),
                          "--summary", str(folder / f"{rid}.json")],
                         stdout=(folder / f"{rid}.log").open("wb"), stderr=subprocess.STDOUT)
        for i, rid in enumerate(ids)
    ]  # fmt: skip
    listener = Listener(endpoint)
    try:
        wait_all(listener, n, 300, serves)
        time.sleep(args.settle)
        router.kill()
        router.wait()
        killed = time.monotonic()
        before = dict(listener.seen)
        time.sleep(args.outage)
        router = start_router()
        back = time.monotonic()
        deadline = back + 60
        while time.monotonic() < deadline and any(
            listener.seen.get(r, -1) <= before[r] for r in ids
        ):
            time.sleep(0.01)
        time.sleep(2)
        with listener.lock:
            firsts = {}
            for r in ids:
                after = [
                    (s, t)
                    for s, t in zip(listener.steps[r], listener.arrivals[r], strict=True)
                    if t > killed
                ]
                firsts[r] = after[0] if after else (None, None)
        for s in serves:
            s.send_signal(signal.SIGINT)
        for s in serves:
            s.wait(60)
    finally:
        listener.close()
        for s in serves:
            if s.poll() is None:
                s.kill()
        router.send_signal(signal.SIGINT)
        router.wait(20)
    print(machine())
    print(f"{n} robots (serve + its pty simulator each), router killed with SIGKILL for "
          f"{args.outage:g} s, then started again on the same port:")  # fmt: skip
    for r in ids:
        summary = json.loads((folder / f"{r}.json").read_text())
        step, at = firsts[r]
        gap = "no message after" if step is None else f"{step - before[r] - 1} ticks unseen"
        again = "-" if at is None else f"{(at - back) * 1e3:.0f} ms"
        print(f"  {r}: last step before {before[r]}, first after {step} ({gap}, the tick ran on); "
              f"published again {again} after the router was ready; whole run: "
              f"{summary['steps']} ticks, missed {summary['missed_ticks']}, lateness p99 "
              f"{summary['lateness_p99_s'] * 1e3:.2f} ms, "
              f"max {summary['lateness_max_s'] * 1e3:.2f} ms, "
              f"motors stopped {summary['motors_stopped']}")  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", default="10,50,100", help="comma-separated fleet sizes")
    parser.add_argument("--layout", choices=("process", "loop", "both"), default="process")
    parser.add_argument("--per-process", type=int, default=10, help="robots a loop process runs")
    parser.add_argument("--seconds", type=float, default=30.0, help="measured window, s")
    parser.add_argument("--settle", type=float, default=5.0, help="wait once all publish, s")
    parser.add_argument("--arena", default="default")
    parser.add_argument("--outage", type=float, help="the router outage figure instead")
    parser.add_argument("--startup", type=float, default=300.0,
                        help="longest wait for every robot to publish, s")  # fmt: skip
    parser.add_argument("--start-interval", type=float, default=0.1,
                        help="the fleet's --start-interval, s")  # fmt: skip
    args = parser.parse_args()
    if args.outage:
        outage(args)
        return 0
    print(machine())
    layouts = ["process", "loop"] if args.layout == "both" else [args.layout]
    for n in (int(x) for x in args.robots.split(",")):
        for layout in layouts:
            r = measure(args, n, layout)
            print(json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
