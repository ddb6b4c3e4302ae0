"""A simulator started with --exit-with-parent goes away when its parent is killed -9.

serve starts the simulated robot in its own session (so a terminal's Ctrl-C reaches serve
first, which then stops the motors through it); without this a kill -9 of serve would leave
the simulator process running forever.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

PARENT = textwrap.dedent(
    """
    import sys, time
    from khepera_rt.sim.pty import spawn_sim_process
    proc, path = spawn_sim_process(*sys.argv[1:], new_session=True)
    print(proc.pid, path, flush=True)
    time.sleep(60)
    """
)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie still answers kill 0: look at its state
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _orphan_after_parent_killed(*sim_args: str) -> int:
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, *sim_args], stdout=subprocess.PIPE, text=True
    )
    assert parent.stdout is not None
    line = parent.stdout.readline().split()
    sim_pid = int(line[0])
    assert line[1].startswith("/dev/")
    parent.send_signal(signal.SIGKILL)
    parent.wait(timeout=10)
    return sim_pid


def test_sim_exits_when_its_parent_is_killed() -> None:
    sim_pid = _orphan_after_parent_killed("--exit-with-parent")
    deadline = time.monotonic() + 10
    while _alive(sim_pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(sim_pid), "the simulator outlived its parent"


def test_sim_without_the_flag_outlives_its_parent() -> None:
    # the control case: the flag is what makes the difference
    sim_pid = _orphan_after_parent_killed()
    try:
        time.sleep(1.0)
        assert _alive(sim_pid)
    finally:
        os.kill(sim_pid, signal.SIGTERM)
        deadline = time.monotonic() + 10
        while _alive(sim_pid) and time.monotonic() < deadline:
            time.sleep(0.05)


def test_sim_keeps_serving_when_nobody_reads_its_logs() -> None:
    # The cause of the control case above failing about one run in three: the parent was
    # killed between reading the device path and the simulator writing its banner to stderr,
    # and the banner's write to the closed pipe (EPIPE) killed the simulator.  Here the
    # stderr reader is gone from the start: the simulator must serve on regardless.
    proc = subprocess.Popen(
        [sys.executable, "-m", "khepera_rt.cli", "sim"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stderr is not None
    proc.stderr.close()
    try:
        path = proc.stdout.readline().decode().strip()
        assert path.startswith("/dev/")
        time.sleep(1.0)
        assert proc.poll() is None, "the simulator died writing to a closed stderr"
        # and it still answers on its port
        import serial

        with serial.Serial(path, 38400, timeout=2) as port:
            port.write(b"B\n")
            assert port.readline().startswith(b"b,")
    finally:
        proc.terminate()
        proc.wait(10)
        proc.stdout.close()
