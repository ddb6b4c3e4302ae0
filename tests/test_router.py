"""``khepera-rt router`` and a robot that joins it as a client (issue 13 item 2).

A real router subprocess on a free loopback port, a real ``serve`` (the pty simulator, real
time) with the shipped ``deploy/zenoh/router-client.json5`` pointed at it, and a subscriber
that is a client of the same router.  The router is killed with SIGKILL and started again on
the same port: serve must tick on meanwhile and publish again, token included, once the router
is back; Ctrl-C then stops its motors, acknowledged.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
import pytest
import zenoh
from test_checkpoint_helpers import free_port

from khepera_rt import router

REPO = Path(__file__).resolve().parent.parent
KHEPERA_RT = [sys.executable, "-m", "khepera_rt.cli"]


def wait_until(
    cond: Callable[[], bool], timeout: float, what: str, *procs: Any, logs: tuple[Path, ...] = ()
) -> None:
    """Poll ``cond`` every 50 ms for at most ``timeout`` s; fail naming ``what``, or a
    process of ``procs`` that exited meanwhile, with the end of each of ``logs``."""
    deadline = time.monotonic() + timeout
    while not cond():
        for p in procs:
            assert p.poll() is None, f"{p.args} exited {p.returncode} while waiting for {what}"
        if time.monotonic() > deadline:
            tails = "".join(f"\n--- {log}:\n{log.read_text()[-2000:]}" for log in logs)
            raise AssertionError(f"timed out after {timeout} s waiting for {what}{tails}")
        time.sleep(0.05)


def stop(proc: subprocess.Popen[bytes], grace: float = 60) -> None:
    """SIGINT (serve, the router and the fleet stop cleanly on it), SIGKILL after ``grace`` s
    (a fleet's children then get SIGTERM from the kernel: PR_SET_PDEATHSIG)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def start_router(endpoint: str, log: Path) -> subprocess.Popen[bytes]:
    """``khepera-rt router --listen endpoint``, once it says it is ready.  A port just freed by
    a killed router may still be taken for a moment: up to 20 tries, 0.25 s apart."""
    for _ in range(20):
        with log.open("wb") as out:
            proc = subprocess.Popen([*KHEPERA_RT, "router", "--listen", endpoint],
                                    stdout=out, stderr=subprocess.STDOUT)  # fmt: skip
        deadline = time.monotonic() + 30
        while proc.poll() is None and "router ready" not in log.read_text():
            assert time.monotonic() < deadline, "the router did not get ready within 30 s"
            time.sleep(0.05)
        if proc.poll() is None:
            return proc
        assert "Address already in use" in log.read_text(), log.read_text()
        time.sleep(0.25)
    raise AssertionError(f"{endpoint} stayed in use: {log.read_text()}")


def client_file(tmp_path: Path, endpoint: str) -> Path:
    """The shipped router-client.json5 with this test's router address in it."""
    text = (REPO / "deploy/zenoh/router-client.json5").read_text()
    path = tmp_path / "client.json5"
    path.write_text(text.replace("tcp/zenoh-router.local:7447", endpoint), encoding="utf-8")
    return path


def client_session(endpoint: str) -> zenoh.Session:
    conf = zenoh.Config.from_json5(json.dumps(router.client_config(endpoint)))
    return zenoh.open(conf)


class States:
    """Every ``state`` message seen, per robot: (step, missed_ticks)."""

    def __init__(self, session: zenoh.Session, key: str = "khepera/*/state") -> None:
        self.lock = threading.Lock()
        self.steps: dict[str, list[int]] = {}
        self.sub = session.declare_subscriber(key, self.on_sample)

    def on_sample(self, sample: zenoh.Sample) -> None:
        data = msgspec.msgpack.decode(sample.payload.to_bytes())
        with self.lock:
            self.steps.setdefault(data["robot_id"], []).append(int(data["step"]))

    def of(self, robot_id: str) -> list[int]:
        with self.lock:
            return list(self.steps.get(robot_id, []))

    def last(self, robot_id: str) -> int:
        steps = self.of(robot_id)
        return steps[-1] if steps else -1


def test_the_built_in_router_and_client_are_the_shipped_files() -> None:
    def fields(conf: zenoh.Config, *keys: str) -> dict[str, Any]:
        return {k: json.loads(conf.get_json(k)) for k in keys}

    keys = ("mode", "listen/endpoints", "scouting/multicast/enabled")
    shipped = zenoh.Config.from_file(str(REPO / "deploy/zenoh/router.json5"))
    built_in = router.router_config(None, None)
    assert fields(built_in, *keys) == fields(shipped, *keys)
    assert router.listen_endpoints(built_in) == ["tcp/127.0.0.1:7447"]
    keys = ("mode", "connect/timeout_ms", "connect/exit_on_failure", "connect/retry",
            "scouting/multicast/enabled")  # fmt: skip
    shipped = zenoh.Config.from_file(str(REPO / "deploy/zenoh/router-client.json5"))
    ours = zenoh.Config.from_json5(json.dumps(router.client_config("tcp/zenoh-router.local:7447")))
    assert fields(ours, *keys, "connect/endpoints") == fields(shipped, *keys, "connect/endpoints")


def test_router_refuses_a_client_file_a_missing_file_and_a_taken_port(tmp_path: Path) -> None:
    client = subprocess.run(
        [*KHEPERA_RT, "router", "--zenoh-config", str(REPO / "deploy/zenoh/router-client.json5")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert client.returncode == 2
    assert "sets mode 'client', not \"router\"" in client.stderr
    missing = subprocess.run([*KHEPERA_RT, "router", "--zenoh-config", str(tmp_path / "no")],
                             capture_output=True, text=True, timeout=60)  # fmt: skip
    assert missing.returncode == 2 and f"no such file {tmp_path / 'no'}" in missing.stderr
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        taken = subprocess.run([*KHEPERA_RT, "router", "--listen", f"tcp/127.0.0.1:{port}"],
                               capture_output=True, text=True, timeout=60)  # fmt: skip
    assert taken.returncode == 2
    assert f"cannot open the zenoh router on tcp/127.0.0.1:{port}" in taken.stderr
    assert "--listen" in taken.stderr


def test_a_robot_ticks_on_while_its_router_is_away_and_publishes_again(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs: list[subprocess.Popen[bytes]] = []
    session = None
    try:
        procs.append(start_router(endpoint, tmp_path / "router.log"))
        session = client_session(endpoint)
        states = States(session)
        summary = tmp_path / "summary.json"
        serve_log = (tmp_path / "serve.log").open("wb")
        serve = subprocess.Popen(
            [*KHEPERA_RT, "serve", "--zenoh-config", str(client_file(tmp_path, endpoint)),
             "--robot-id", "r1", "--status", "off", "--summary", str(summary), "--seed", "3"],
            stdout=serve_log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        procs.append(serve)
        wait_until(lambda: len(states.of("r1")) >= 10, 60, "10 states through the router", serve)

        procs[0].kill()  # the router goes away, as a crashed router host
        procs[0].wait(10)
        before = states.last("r1")
        time.sleep(1.5)  # the outage: not a measurement, the benchmark measures it
        assert serve.poll() is None
        procs[0] = start_router(endpoint, tmp_path / "router2.log")

        wait_until(lambda: len([s for s in states.of("r1") if s > before]) >= 5, 30,
                   "5 states through the restarted router", serve,
                   logs=(tmp_path / "router2.log", tmp_path / "serve.log"))  # fmt: skip
        after = min(s for s in states.of("r1") if s > before)
        # serve ticked while no router existed: the first step published again is further on
        assert after > before + 1, (before, after, (tmp_path / "serve.log").read_text()[-2000:])

        def alive() -> bool:
            replies = session.liveliness().get("khepera/r1/alive", timeout=2)
            return any(r.ok is not None for r in replies)

        wait_until(alive, 20, "r1's liveliness token on the restarted router", serve)

        serve.send_signal(signal.SIGINT)
        assert serve.wait(30) == 0, (tmp_path / "serve.log").read_text()
        result = json.loads(summary.read_text())
        # on a failure, say what serve saw: its summary and its log
        log = (tmp_path / "serve.log").read_text()
        seen = (result, log[-4000:])
        assert result["motors_stopped"] is True, seen
        assert result["stop_reason"] == "SIGINT", seen
        assert result["steps"] >= states.last("r1"), seen
        # The serial link is not what this test is about, and it must not be asserted free of
        # faults: the simulated robot is another real-time process, and on a loaded machine (CI
        # runs four test workers on two cores) it can miss the 50 ms reply deadline once.  That
        # happened here in 2 of about 20 suite runs ("no reply to N, O within 50 ms", regained
        # on the next tick, tick lateness never above 12 ms).  What must hold is that serve
        # got every lost link back and kept ticking (the stop itself may land on a lost tick).
        assert 0 <= log.count("link lost") - log.count("link regained") <= 1, seen
    finally:
        if session is not None:
            session.close()
        for proc in reversed(procs):
            stop(proc)


def test_router_zenohd_missing_is_named() -> None:
    import shutil

    if shutil.which("zenohd"):
        pytest.skip("zenohd is installed here: the flag runs it")
    out = subprocess.run([*KHEPERA_RT, "router", "--zenohd"], capture_output=True, text=True,
                         timeout=60)  # fmt: skip
    assert out.returncode == 2 and "zenohd is not on PATH" in out.stderr
