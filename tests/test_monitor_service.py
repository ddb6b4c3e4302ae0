"""The monitor: its model from plain messages, and the real process over a loopback zenoh peer."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).parent))

from test_checkpoint_helpers import free_port

from khepera_rt import messages
from services.monitor.model import BusModel
from services.monitor.view import render_text

KHEPERA_RT = [sys.executable, "-m", "khepera_rt.cli"]


def _state(robot: str, step: int, goals: int, n_parted: int = 0) -> messages.StateSnapshot:
    return messages.StateSnapshot(
        robot_id=robot,
        step=step,
        time=step * 0.1,
        base_state=87,
        state=87 if n_parted == 0 else 162,
        action=step % 4,
        reward=-5.0,
        total_reward=step * 0.5,
        goals=goals,
        collisions=2,
        n_states=162 + n_parted,
        n_parted=n_parted,
        lateness=0.004,
        missed_ticks=1,
        link_ok=step % 2 == 0,
    )


def _sensors(robot: str, step: int) -> messages.SensorSnapshot:
    return messages.SensorSnapshot(
        robot_id=robot,
        step=step,
        time=step * 0.1,
        proximity=[0, 1023, 512, 100, 0, 0, 0, 900],
        light=[512, 0, 256, 500, 500, 500, 500, 500],
        group_means=[511.5, 306.0, 0.0, 450.0, 128.0],
    )


def test_model_growth_table_liveliness_and_bad_input() -> None:
    m = BusModel()
    assert "No robot" in render_text(m, "test", now=100.0)
    m.liveliness("khepera/r1/alive", True, now=100.0)
    for step in range(0, 3001, 10):
        m.ingest("khepera/r1/state", messages.encode(_state("r1", step, step // 100, step // 500)))
    m.ingest("khepera/r1/sensors", messages.encode(_sensors("r1", 3000)))
    m.ingest(
        "khepera/r1/events",
        messages.encode(
            messages.Event(robot_id="r1", step=2999, time=0.0, kind="partition", detail="87->165")
        ),
    )
    assert m.ingest("khepera/r1/state", b"\xc1garbage") is None
    view = m.robots["r1"]
    assert [(g.step, g.n_parted, g.goals, g.partial) for g in view.growth] == [
        (1000, 2, 10, False),
        (2000, 4, 10, False),
        (3000, 6, 10, False),
    ]
    text = render_text(m, "test", now=100.5)
    assert "== r1  ALIVE" in text
    assert "[" + "#" * 20 + "] 1023" in text  # proximity 1023: a full bar
    assert "[" + "#" * 20 + "]   0" in text  # light 0 is the brightest: a full bar
    assert "base state 87  state 162 (parted)" in text
    assert "partition  87->165" in text
    assert "undecodable messages: 1" in text
    m.liveliness("khepera/r1/alive", False, now=200.0)
    assert "GONE since" in render_text(m, "test", now=201.0)
    # Joined in the middle of a window: that row is marked partial.
    late = BusModel("r2")
    for step in range(1500, 2001, 10):
        late.ingest("k", messages.encode(_state("r2", step, step // 100)))
    late.ingest("k", messages.encode(_state("r1", 5, 0)))  # not the chosen robot
    assert [(g.step, g.partial) for g in late.robots["r2"].growth] == [(2000, True)]
    assert set(late.robots) == {"r2"}


class Robot:
    """A fake robot in the test process: a liveliness token and messages every 50 ms."""

    def __init__(self, session: zenoh.Session, robot_id: str) -> None:
        self.session, self.robot_id = session, robot_id
        self.token = session.liveliness().declare_token(messages.key(robot_id, "alive"))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        step = 0
        deadline = time.monotonic() + 30
        while not self.stop.is_set() and time.monotonic() < deadline:
            step += 1
            rid = self.robot_id
            self.session.put(messages.key(rid, "state"), messages.encode(_state(rid, step, 1)))
            self.session.put(messages.key(rid, "sensors"), messages.encode(_sensors(rid, step)))
            if step % 5 == 0:
                event = messages.Event(robot_id=rid, step=step, time=0.0, kind="goal")
                self.session.put(messages.key(rid, "events"), messages.encode(event))
            self.stop.wait(0.05)

    def leave(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.token.undeclare()


def test_once_shows_no_robot_when_nothing_publishes() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nobody listens there
    out = subprocess.run(
        [*KHEPERA_RT, "monitor", "--once", "--wait", "0.3", "--endpoint", endpoint],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert "No robot: nothing publishes on khepera/*/**" in out.stdout
    assert endpoint in out.stdout


def test_once_and_record_against_a_publishing_robot(
    peer: tuple[zenoh.Session, str], tmp_path: Path
) -> None:
    session, endpoint = peer
    robot = Robot(session, "r7")
    record = tmp_path / "rec.jsonl"
    try:
        out = subprocess.run(
            [
                *KHEPERA_RT,
                "monitor",
                "--once",
                "--wait",
                "1.5",
                "--endpoint",
                endpoint,
                "--record",
                str(record),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        robot.leave()
    assert out.returncode == 0, out.stderr
    assert "== r7  ALIVE" in out.stdout
    assert "proximity (nearer ->)" in out.stdout
    assert "total reward" in out.stdout
    lines = [json.loads(line) for line in record.read_text().splitlines()]
    keys = {line["key"] for line in lines}
    assert {"khepera/r7/state", "khepera/r7/sensors", "khepera/r7/alive"} <= keys
    states = [line["message"] for line in lines if line["key"] == "khepera/r7/state"]
    assert states and all(s["type"] == "state" and s["robot_id"] == "r7" for s in states)
    steps = [s["step"] for s in states]
    assert steps == sorted(steps)
    alive = next(line for line in lines if line["key"] == "khepera/r7/alive")
    assert alive["alive"] is True and alive["t"] > 0


def test_live_dashboard_follows_robots_coming_and_going(
    peer: tuple[zenoh.Session, str], tmp_path: Path
) -> None:
    session, endpoint = peer
    record = tmp_path / "live.jsonl"
    proc = subprocess.Popen(
        [
            *KHEPERA_RT,
            "monitor",
            "--endpoint",
            endpoint,
            "--record",
            str(record),
            "--duration",
            "6",
            "--refresh",
            "10",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(1.5)  # the monitor starts with nobody there
        first = Robot(session, "a1")
        time.sleep(1.5)
        first.leave()
        time.sleep(0.5)
        second = Robot(session, "b2")
        time.sleep(1.0)
        stdout, stderr = proc.communicate(timeout=30)
        second.leave()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert proc.returncode == 0, stderr
    alive = [
        (r["key"], r["alive"])
        for r in map(json.loads, record.read_text().splitlines())
        if "alive" in r
    ]
    assert alive[:3] == [
        ("khepera/a1/alive", True),
        ("khepera/a1/alive", False),
        ("khepera/b2/alive", True),
    ]
    # The final frame (a non-terminal gets it at exit) shows b2 alive and a1 gone.
    assert "b2" in stdout and "ALIVE" in stdout
    assert "GONE since" in stdout
