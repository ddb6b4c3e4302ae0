"""A zenoh client whose router is not there says what it waits for, instead of nothing.

With the shipped client files (``mode: "client"``, ``connect/timeout_ms: -1``), a serve or a
service started before its router waits in ``zenoh.open`` until the router answers.  It used
to wait without a word; after a few seconds it now says what it is waiting for.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
from pathlib import Path

from _lines import LineReader

from khepera_rt import bus

REPO = Path(__file__).resolve().parents[1]


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_monitor_waiting_for_its_router_says_so(tmp_path: Path) -> None:
    client = tmp_path / "client.json5"
    endpoint = f"tcp/127.0.0.1:{_closed_port()}"
    client.write_text(
        f'{{ mode: "client", connect: {{ endpoints: ["{endpoint}"], timeout_ms: -1, '
        "exit_on_failure: false }, scouting: { multicast: { enabled: false } } }"
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "khepera_rt.cli", "monitor", "--zenoh-config", str(client),
         "--headless", "--duration", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        lines = LineReader(proc.stderr)
        said = ""
        for _ in range(20):  # bounded: the notice comes after bus.OPEN_NOTICE_S
            said = lines.line(bus.OPEN_NOTICE_S + 20)
            if "still opening the zenoh session" in said or not said:
                break
        assert "still opening the zenoh session" in said, said
        assert str(client) in said and "router" in said
        assert proc.poll() is None  # it is still waiting: the notice did not end it
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
