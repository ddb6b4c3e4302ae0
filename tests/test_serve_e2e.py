"""End to end: ``khepera-rt serve`` over a real pty against the simulator process, with a
real zenoh subscriber in another process validating every message against ``schemas/``."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import serial
from _lines import LineReader

from khepera_rt.sim.pty import running_sim

REPO = Path(__file__).resolve().parent.parent
SERVE = [sys.executable, "-m", "khepera_rt.cli", "serve"]


class Subscriber:
    """The conftest subscriber program in its own process (``--linger``: until stdin closes)."""

    def __init__(self, script: Path, endpoint: str, robot: str, seconds: float, want: int):
        self.proc = subprocess.Popen(
            [sys.executable, str(script), endpoint, robot, str(REPO / "schemas"),
             str(seconds), str(want), "--linger"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert self.proc.stdout is not None
        self.out = LineReader(self.proc.stdout)
        assert self.out.line(30).strip() == "READY"

    def first_report(self) -> dict:  # type: ignore[type-arg]
        assert self.proc.stdout is not None
        return json.loads(self.out.line(60))

    def final_report(self) -> dict:  # type: ignore[type-arg]
        assert self.proc.stdin is not None and self.proc.stdout is not None
        time.sleep(0.3)  # the last events (stop) are in flight
        self.proc.stdin.write("\n")
        self.proc.stdin.flush()
        report = json.loads(self.out.line(30))
        self.proc.wait(10)
        return report

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


def serve(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*SERVE, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO
    )


def test_default_serve_publishes_valid_messages_and_sigterm_stops_it(
    tmp_path: Path, subscriber_script: Path, loopback_endpoint: str, zenoh_config_file: Path
) -> None:
    summary = tmp_path / "summary.json"
    proc = serve(
        "--robot-id", "e2e", "--zenoh-config", str(zenoh_config_file),
        "--summary", str(summary), "--set", "runtime.weights_every=10",
    )  # fmt: skip
    sub = crashing = None
    try:
        # a subscriber that crashes mid-run changes nothing for serve
        crashing = Subscriber(subscriber_script, loopback_endpoint, "e2e", seconds=40, want=30)
        crashing.proc.send_signal(signal.SIGKILL)
        sub = Subscriber(subscriber_script, loopback_endpoint, "e2e", seconds=40, want=30)
        report = sub.first_report()
        assert report["errors"] == []
        assert report["seen"]["state"] >= 30 and report["seen"]["sensors"] >= 30
        assert report["seen"]["weights"] >= 1
        assert report["alive"] == ["khepera/e2e/alive"]
        assert isinstance(report["weights_on_demand"], int)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        final = sub.final_report()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        if sub is not None:
            sub.kill()
        if crashing is not None:
            crashing.kill()
    assert final["errors"] == []
    assert final["events"][-1] == "stop" and "motors stopped" in final["details"][-1]
    result = json.loads(summary.read_text())
    assert result["stop_reason"] == "SIGTERM" and result["motors_stopped"] is True
    assert result["mode"] == "pty-sim" and result["steps"] >= 30
    assert "summary (SIGTERM)" in out


def test_sigterm_leaves_a_real_port_robot_with_its_wheels_stopped(tmp_path: Path) -> None:
    """The robot is read back after serve exits, on its own port: its wheels are at 0, 0."""
    with running_sim("--seed", "5", "--baud", "38400") as (_sim, path):
        summary = tmp_path / "summary.json"
        proc = serve("--port", path, "--no-bus", "--summary", str(summary), "--status", "lines")
        try:
            # Wait until serve has stepped the robot a few times (every action sets non-zero
            # wheel speeds), read from its status lines (one every 5 s), not a fixed sleep: on
            # a loaded machine serve's start can take longer than the sleep was.
            assert proc.stdout is not None and proc.stderr is not None
            out = LineReader(proc.stdout)
            steps = 0
            for _ in range(12):  # at most 12 lines, each within 30 s
                line = out.line(timeout=30)
                assert line, f"serve ended before stepping: {proc.stderr.read()}"
                if line.startswith("step "):
                    steps = int(line.split()[1])
                    if steps >= 5:
                        break
            assert steps >= 5 and proc.poll() is None
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)
            err = proc.stderr.read()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode == 0, err
        result = json.loads(summary.read_text())
        assert result["steps"] >= 5 and result["motors_stopped"] is True
        assert result["mode"] == "serial"
        with serial.Serial(path, 38400, stopbits=2, timeout=1.0) as port:
            port.reset_input_buffer()
            port.write(b"E\n")
            reply = port.readline()
        assert reply == b"e,0,0\r\n"


def test_injected_faults_are_counted_published_and_survived(
    tmp_path: Path, subscriber_script: Path, loopback_endpoint: str
) -> None:
    summary = tmp_path / "summary.json"
    sub = Subscriber(subscriber_script, loopback_endpoint, "faulty", seconds=60, want=10_000)
    # A reset banner every simulated second, not one at 3 s: the simulator's clock starts
    # with its process, so how many ticks came before a banner depended on the machine's
    # load, and a lone banner that fell on a reopen (after a run of faults) was taken, as it
    # must be, for the reset an open expects and never counted (1 run in 4 at a load
    # average near 9).  Of six, the ones between reopens fail their ticks.
    proc = serve(
        "--robot-id", "faulty", "--set", f"bus.endpoint={loopback_endpoint}", "--steps", "60",
        "--summary", str(summary), "--seed", "2",
        "--sim-arg=--junk-rate=0.06", "--sim-arg=--drop-rate=0.04",
        "--sim-arg=--truncate-rate=0.04", "--sim-arg=--banner-every=1",
        "--sim-arg=--vanish-after=4", "--sim-arg=--reappear-after=0.5",
    )  # fmt: skip
    try:
        _out, err = proc.communicate(timeout=90)
        sub.first_report()  # returns on the stop event
        final = sub.final_report()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        sub.kill()
    assert proc.returncode == 0, err
    result = json.loads(summary.read_text())
    assert result["steps"] == 60 and result["motors_stopped"] is True
    assert result["link_faults"] > 0 and result["reopens"] >= 1
    assert final["errors"] == []
    kinds = {d.split(":")[0] for e, d in zip(final["events"], final["details"], strict=True)
             if e == "link_fault"}  # fmt: skip
    assert {"junk", "timeout", "banner"} <= kinds | {"truncated"}, kinds
    # The vanish is seen one of two ways. If serve holds the port when the device goes, its
    # read fails: a "closed" link fault. If a run of failed ticks had serve reopening the port
    # just then (its first backoff pauses are far shorter than the 0.5 s the device is gone),
    # the attempts to open the vanished path fail, and serve warns of each; the bus already
    # had that link_lost.  (The second, once in two full runs on a loaded 2-core machine, was
    # this test's flake while it required "closed".)
    assert "closed" in kinds or "reopen failed: closed: cannot open serial port" in err, (
        kinds, err[-2000:])  # fmt: skip
    assert "link_lost" in final["events"] and "link_regained" in final["events"]
    # the learner saw only good ticks and went on learning after the port came back
    states_after = final["seen"]["state"]
    assert 0 < states_after <= 60 - result["link_faults"]
