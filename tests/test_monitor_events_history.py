"""The monitor gets every start and resume event, also of a serve that (re)started after it
(issue 12 item 5): a serve publishes them before the monitor's session has reached it, so the
runtime keeps its recent events for late subscribers and the monitor asks for them."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from test_checkpoint_helpers import free_port

from khepera_rt import messages
from services.monitor.model import BusModel

KHEPERA_RT = [sys.executable, "-m", "khepera_rt.cli"]


def _events(record: Path) -> list[dict[str, object]]:
    out = []
    if not record.exists():
        return out
    for line in record.read_text().splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue  # the line being written
        if str(row.get("key", "")).endswith("/events"):
            out.append(row["message"])
    return out


def _wait(cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _serve(endpoint: str, tmp: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*KHEPERA_RT, "serve", "--status", "off", "--set", f"bus.endpoint={endpoint}",
         "--set", "runtime.weights_every=10", "--checkpoint-dir", str(tmp / "ckpt"), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip


def _stop(proc: subprocess.Popen[str]) -> None:
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, out + err


def test_monitor_sees_the_start_and_resume_of_a_restarted_serve(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    record = tmp_path / "record.jsonl"
    monitor = subprocess.Popen(
        [*KHEPERA_RT, "monitor", "--headless", "--endpoint", endpoint, "--record", str(record)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        first = _serve(endpoint, tmp_path)
        _wait(lambda: any(e["kind"] == "start" for e in _events(record)), 30, "the first start")
        _wait(lambda: (tmp_path / "ckpt").exists() and any((tmp_path / "ckpt").glob("*.ckpt")),
              30, "a checkpoint")  # fmt: skip
        _stop(first)
        again = _serve(endpoint, tmp_path, "--resume", str(tmp_path / "ckpt"))
        _wait(lambda: [e["kind"] for e in _events(record)].count("start") >= 2, 30,
              "the restarted serve's start")  # fmt: skip
        _wait(lambda: any(e["kind"] == "resumed" for e in _events(record)), 30, "its resume")
        _stop(again)
        _wait(lambda: [e["kind"] for e in _events(record)].count("stop") >= 2, 30, "two stops")
    finally:
        monitor.send_signal(signal.SIGTERM)
        monitor.communicate(timeout=30)
    kinds = [e["kind"] for e in _events(record)]
    # each event once, in order: no event is lost and none comes twice from the history
    assert kinds.count("start") == 2 and kinds.count("stop") == 2, kinds
    assert kinds.count("resumed") == 1, kinds
    assert kinds.index("resumed") > kinds.index("stop"), kinds


def test_a_monitor_that_joins_late_gets_the_start_and_counts_from_it(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    began = time.monotonic()
    serve = _serve(endpoint, tmp_path)
    try:
        # its first checkpoint comes ticks after its start event: from then on, the start
        # event's time is in the past however long the serve took to start (a loaded machine)
        _wait(lambda: any((tmp_path / "ckpt").glob("*.ckpt")), 60, "the serve's first checkpoint")
        assert serve.poll() is None, serve.communicate()
        time.sleep(3.0)  # the start event is long gone when the monitor arrives
        once = subprocess.run(
            [*KHEPERA_RT, "monitor", "--once", "--wait", "2", "--endpoint", endpoint],
            capture_output=True,
            text=True,
            timeout=60,
        )
        ran = time.monotonic() - began
    finally:
        _stop(serve)
    assert once.returncode == 0, once.stderr
    # "running for" counts from the start event's own time, so it covers the 3 s before
    # the monitor came ("seen for" would be all a monitor without the history could say)
    match = re.search(r"ALIVE, running for (\d+) s", once.stdout)
    assert match, once.stdout
    assert 3 <= int(match.group(1)) <= round(ran) + 1, (match.group(0), ran)


def test_the_model_dates_a_start_from_history_by_when_it_was_sent() -> None:
    model = BusModel(None)
    start = messages.Event(robot_id="r1", step=0, time=1.0, kind="start", detail="")
    model.ingest("khepera/r1/events", messages.encode(start), now=1000.0, sent_at=940.0)
    assert model.robots["r1"].started_at == 940.0
    # a sender's clock ahead of ours never dates a start in our future
    model.ingest("khepera/r1/events", messages.encode(start), now=2000.0, sent_at=2005.0)
    assert model.robots["r1"].started_at == 2000.0
