"""The checkpoint service as a real process against a real zenoh peer on a free loopback port."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

sys.path.insert(0, str(Path(__file__).parent))

from test_checkpoint_helpers import make_snapshot

from khepera_rt import checkpoint as ck
from khepera_rt import messages

KHEPERA_RT = [sys.executable, "-m", "khepera_rt.cli"]


class Proc:
    """A subprocess whose stdout lines are collected by a thread, so waits are bounded."""

    def __init__(self, argv: list[str], cwd: Path | None = None) -> None:
        self.popen = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=cwd,
        )
        self.lines: list[str] = []
        self.errors: list[str] = []
        threading.Thread(
            target=self._read, args=(self.popen.stdout, self.lines), daemon=True
        ).start()
        threading.Thread(
            target=self._read, args=(self.popen.stderr, self.errors), daemon=True
        ).start()

    @staticmethod
    def _read(stream: object, into: list[str]) -> None:
        for line in stream:  # type: ignore[attr-defined]
            into.append(line.rstrip("\n"))

    def wait_line(self, text: str, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(text in line for line in self.lines):
                return
            if self.popen.poll() is not None:
                time.sleep(0.2)
                break
            time.sleep(0.05)
        raise AssertionError(f"no {text!r} from {self.popen.args}: {self.lines} {self.errors}")

    def stop(self, timeout: float = 10.0) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
        return self.popen.wait(timeout)

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait(10)


def wait_for(condition: object, timeout: float = 10.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():  # type: ignore[operator]
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _matching(pub: zenoh.Publisher) -> bool:
    status = pub.matching_status
    return bool(getattr(status, "matching", status))


def _service(directory: Path, endpoint: str, *extra: str) -> Proc:
    proc = Proc(
        [*KHEPERA_RT, "checkpoint", "--dir", str(directory), "--endpoint", endpoint, *extra]
    )
    proc.wait_line("ready")
    return proc


def _steps(directory: Path, robot: str) -> list[int]:
    names = [ck.CheckpointName.parse(p.name) for p in directory.iterdir()]
    return sorted(n.step for n in names if n is not None and n.robot_id == robot)


def test_service_stores_prunes_and_answers_queries(
    peer: tuple[zenoh.Session, str], tmp_path: Path
) -> None:
    session, endpoint = peer
    store = tmp_path / "ckpt"
    service = _service(store, endpoint, "--keep", "3")
    try:
        # BLOCK: a burst of 55 kB puts on a loaded machine must not be dropped by our own
        # publisher's queue; what is under test is the service, not zenoh's congestion control
        block = zenoh.CongestionControl.BLOCK
        pub1 = session.declare_publisher(messages.key("r1", "weights"), congestion_control=block)
        pub2 = session.declare_publisher(messages.key("r2", "weights"), congestion_control=block)
        wait_for(lambda: _matching(pub1) and _matching(pub2), 15, "the service's subscriber")
        published = {}
        for step in (100, 200, 300, 400, 500):
            published[step] = make_snapshot("r1", step, seed=step)
            pub1.put(messages.encode(published[step]))
        pub2.put(b"\x93not a snapshot")  # junk on the key: logged, not fatal
        bad = make_snapshot("r2", 70)
        bad = type(bad)(**{**{f: getattr(bad, f) for f in bad.__struct_fields__}, "goals": -1})
        pub2.put(messages.encode(bad))  # fails validation: not stored
        pub2.put(messages.encode(make_snapshot("r2", 50)))
        wait_for(lambda: _steps(store, "r1") == [300, 400, 500], 15, "r1 checkpoints 300..500")
        wait_for(lambda: _steps(store, "r2") == [50], 15, "r2 checkpoint 50")
        assert service.popen.poll() is None

        got = ck.query_latest(session, "r1", timeout=5)
        assert got == published[500]
        # The newest file goes bad on disk: the service answers with the previous good one.
        newest = max(store.glob("r1-*.ckpt"))
        newest.write_bytes(newest.read_bytes()[:100])
        assert ck.query_latest(session, "r1", timeout=5) == published[400]
        with pytest.raises(ck.CheckpointError, match="no good checkpoint"):
            ck.query_latest(session, "nobody", timeout=5)
        assert service.stop() == 0
    finally:
        service.kill()
    log = "\n".join(service.errors)
    assert "does not decode" in log
    assert "goals -1 is negative" in log

    # A restarted service answers from what is on disk.
    service = _service(store, endpoint, "--robot-id", "r1")
    try:
        assert "rejected" in "\n".join(service.errors)  # reports the truncated file at start
        wait_for(lambda: _queryable_up(session), 15, "the restarted service's queryable")
        assert ck.query_latest(session, "r1", timeout=5).step == 400
    finally:
        assert service.stop() == 0


def _queryable_up(session: zenoh.Session) -> bool:
    try:
        ck.query_latest(session, "r1", timeout=1)
    except ck.CheckpointError:
        return False
    return True


def test_verify_prints_good_and_rejected(tmp_path: Path) -> None:
    paths = [ck.write_checkpoint(tmp_path, make_snapshot("r1", s)) for s in (100, 200)]
    paths[1].write_bytes(b"KHEPCKPT" + os.urandom(60))
    out = subprocess.run(
        [*KHEPERA_RT, "checkpoint", "--verify", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 1, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith("good") and "step=100" in lines[0]
    assert lines[1].startswith("REJECTED") and paths[1].name in lines[1]
    assert f"resume r1: {paths[0]} (step 100)" in out.stdout
    paths[0].unlink()
    out = subprocess.run(
        [*KHEPERA_RT, "checkpoint", "--list", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "resume r1: NO GOOD CHECKPOINT" in out.stdout
