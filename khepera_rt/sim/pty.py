"""The simulated Khepera behind a pseudo-terminal, so any serial client can open it.

:func:`serve_pty` opens a pty pair, tells its caller the device path (``/dev/pts/N``; with
``link`` also a stable symlink), and serves the firmware on the master side until stopped:
a client opens the path with pyserial, ``python -m serial.tools.miniterm`` or anything that
opens ``/dev/ttyUSB0``.

Clocks:

* real time (default): the simulated time is the wall time since the start; each request
  is handled at the time its last byte arrived.
* lockstep (``lockstep=TICK``): the simulated time stands still except that each ``D``
  request advances it by ``TICK`` seconds after its reply.  A client that sends ``N``, ``O``,
  ``D`` a tick then sees exactly what the in-process firmware shows for
  ``advance_to(k * TICK)`` then the same requests, whatever the scheduling jitter: this is
  the mode the pty-versus-in-process equality test uses.

Wire time (``baud``): each character costs 11 bits (8N2) on the line, both ways; a request
is handled when its last byte would have arrived and a reply is written when its last byte
would have left, so a 9600-baud robot really is slow.

Faults come from the firmware's :class:`~khepera_rt.sim.firmware.FaultPlan`; when the
device vanishes the pty is closed (the client's reads fail, the path disappears, the link
is removed) and, with ``reappear_after``, a new pty appears after that many seconds (the
link then points to it, as udev would do for a re-plugged adapter).  The robot goes on
moving meanwhile (in real time), as a robot whose cable is pulled does.

:func:`spawn_sim_process` starts ``khepera-rt sim`` as a real subprocess and returns it and
the device path; :func:`running_sim` is the same as a context manager.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
import sys
import time
import tty
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING

if TYPE_CHECKING:
    # only the simulator process itself serves a firmware (and imports it, with the engine's
    # numba kernels); a serve or a fleet that spawns one needs none of it
    from khepera_rt.sim.firmware import SimulatedFirmware

BITS_PER_CHAR = 11
"""8 data bits, 2 stop bits and a start bit."""


class _Pty:
    def __init__(self, link: Path | None) -> None:
        self.master, self.slave = os.openpty()
        # Raw mode on our side too: no echo, no line editing, no CR/LF translation.
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.link = link
        if link is not None:
            tmp = link.with_name(link.name + ".tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self.path)
            tmp.replace(link)

    def close(self) -> None:
        if self.link is not None:
            with contextlib.suppress(FileNotFoundError):
                if self.link.is_symlink() and os.readlink(self.link) == self.path:
                    self.link.unlink()
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


def serve_pty(
    fw: SimulatedFirmware,
    *,
    baud: int | None = None,
    link: str | Path | None = None,
    on_ready: Callable[[str], None] = lambda path: None,
    should_stop: Callable[[], bool] = lambda: False,
    wakeup_fd: int | None = None,
    log: Callable[[str], None] = lambda text: None,
    lock: contextlib.AbstractContextManager[object] | None = None,
    t0: float | None = None,
) -> None:
    """Serve ``fw`` behind a pty until ``should_stop()`` (checked at least every 50 ms).

    ``on_ready(path)`` is called once the device can be opened (and again with the new path
    after a reappearance); ``wakeup_fd`` (a pipe's read end) wakes the loop early.  Several
    firmwares over one shared engine, each served by its own thread, pass the engine's
    ``lock`` (held around every call into the firmware) and one clock origin ``t0`` (a
    ``time.monotonic()``; default: now).
    """
    from khepera_rt.sim.firmware import DeviceVanished

    char_time = BITS_PER_CHAR / baud if baud else 0.0
    link_path = Path(link) if link is not None else None
    guard = lock if lock is not None else contextlib.nullcontext()
    pty = _Pty(link_path)
    on_ready(pty.path)
    if t0 is None:
        t0 = time.monotonic()
    realtime = fw.lockstep is None
    inbox: deque[tuple[float, bytes]] = deque()  # (time the last byte arrives, bytes)
    outbox: deque[tuple[float, bytes]] = deque()  # (time the last byte leaves, bytes)
    rx_free = tx_free = t0

    def send(data: bytes, now: float) -> None:
        nonlocal tx_free
        if not data:
            return
        done = max(now, tx_free) + len(data) * char_time
        tx_free = done
        outbox.append((done, data))

    try:
        while not should_stop():
            now = time.monotonic()
            try:
                with guard:
                    while inbox and inbox[0][0] <= now:
                        due, chunk = inbox.popleft()
                        if realtime:
                            fw.advance_to(due - t0)
                        send(fw.receive(chunk), due)
                    if realtime:
                        fw.advance_to(now - t0)
                        send(fw.poll(), now)
                    elif fw.vanished:
                        raise DeviceVanished(5, "vanished")
            except DeviceVanished:
                log(f"device {pty.path} vanished at {fw.time:.2f} s (fault plan)")
                pty.close()
                inbox.clear()
                outbox.clear()
                delay = fw.faults.reappear_after
                # The robot itself goes on: a pulled cable stops nothing but the talking.
                if delay is None:
                    # Gone for good: stay alive (a parent stops us) but serve nothing.
                    while not should_stop():
                        _wait(wakeup_fd, 0.05)
                        if realtime:
                            with guard:
                                fw.advance_to(time.monotonic() - t0)
                    break
                end = time.monotonic() + delay
                while time.monotonic() < end and not should_stop():
                    _wait(wakeup_fd, min(0.05, end - time.monotonic()))
                    if realtime:
                        with guard:
                            fw.advance_to(time.monotonic() - t0)
                with guard:
                    fw.reappear()
                pty = _Pty(link_path)
                log(f"device reappeared at {pty.path}")
                on_ready(pty.path)
                continue
            while outbox and outbox[0][0] <= now:
                _, data = outbox.popleft()
                _write_all(pty.master, data)
            deadlines: list[float] = []
            if inbox:
                deadlines.append(inbox[0][0])
            if outbox:
                deadlines.append(outbox[0][0])
            timeout = 0.05 if not deadlines else max(0.0, min(min(deadlines) - now, 0.05))
            fds = [pty.master] + ([wakeup_fd] if wakeup_fd is not None else [])
            ready, _, _ = select.select(fds, [], [], timeout)
            if wakeup_fd is not None and wakeup_fd in ready:
                with contextlib.suppress(OSError):
                    os.read(wakeup_fd, 512)
            if pty.master in ready:
                try:
                    data = os.read(pty.master, 4096)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    # EIO: no process has the slave open; ours does, so this is transient.
                    time.sleep(0.01)
                    continue
                arrived = time.monotonic()
                due = max(arrived, rx_free) + len(data) * char_time if char_time else arrived
                rx_free = due
                inbox.append((due, data))
        if realtime:
            # The robot moved on until now, not until the last look (up to 50 ms ago): what
            # the caller reports on stopping (how far it went since the last command) counts
            # all of it.
            with guard:
                fw.advance_to(time.monotonic() - t0)
    finally:
        pty.close()


def _wait(fd: int | None, timeout: float) -> None:
    if timeout <= 0:
        return
    if fd is None:
        time.sleep(timeout)
        return
    ready, _, _ = select.select([fd], [], [], timeout)
    if ready:
        with contextlib.suppress(OSError):
            os.read(fd, 512)


def _write_all(fd: int, data: bytes) -> None:
    # A line with nobody reading loses what does not fit, as a UART would.
    view = memoryview(data)
    deadline = time.monotonic() + 0.2
    while view and time.monotonic() < deadline:
        try:
            n = os.write(fd, view)
        except BlockingIOError:
            select.select([], [fd], [], 0.01)
            continue
        except OSError:
            return
        view = view[n:]


# --- the subprocess helper ------------------------------------------------------------------


def spawn_sim_process(
    *args: str,
    timeout: float = 15.0,
    env: dict[str, str] | None = None,
    new_session: bool = False,
) -> tuple[subprocess.Popen[bytes], str]:
    """Start ``khepera-rt sim *args`` as a subprocess; return it and the device path.

    The path is the first line the process prints.  Stop the process with
    :func:`stop_sim_process` (SIGTERM, then SIGKILL after a grace period).
    """
    proc, paths = spawn_shared_sim_process(
        1, *args, timeout=timeout, env=env, new_session=new_session
    )
    return proc, paths[0]


def spawn_shared_sim_process(
    robots: int,
    *args: str,
    timeout: float = 15.0,
    env: dict[str, str] | None = None,
    new_session: bool = False,
    stderr: int | IO[bytes] = subprocess.PIPE,
) -> tuple[subprocess.Popen[bytes], list[str]]:
    """Start ``khepera-rt sim --robots N *args`` (N > 1; N = 1: a plain ``sim``) as a
    subprocess; return it and the N device paths it prints, robot 1 first.  ``stderr``: where
    its log goes (default a pipe, read when it fails to start)."""
    more = ["--robots", str(robots)] if robots > 1 else []
    cmd = [sys.executable, "-m", "khepera_rt.cli", "sim", *more, *args]
    proc = subprocess.Popen(
        cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=stderr, env=env,
        start_new_session=new_session,  # True: a terminal's Ctrl-C does not reach it
    )
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout
    text = b""
    fd = proc.stdout.fileno()
    while text.count(b"\n") < robots:
        left = deadline - time.monotonic()
        if left <= 0 or proc.poll() is not None:
            err = ""
            status = proc.poll()
            if status is not None and proc.stderr is not None:
                err = proc.stderr.read().decode(errors="replace")
            stop_sim_process(proc)
            what = (
                f"exited with status {status} before printing its device path"
                if status is not None
                else f"did not print its device path within {timeout:g} s"
            )
            raise RuntimeError(f"khepera-rt sim {what}" + (f": {err.strip()}" if err else ""))
        ready, _, _ = select.select([fd], [], [], min(left, 0.1))
        if ready:
            # a byte at a time: nothing past the paths is taken from the pipe
            chunk = os.read(fd, 1)
            if not chunk:
                continue
            text += chunk
    return proc, text.decode().split()


def stop_sim_process(proc: subprocess.Popen[bytes], grace: float = 5.0) -> int:
    """Stop a simulator started by :func:`spawn_sim_process`; return its exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(grace)
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()
    return int(proc.returncode)


@contextlib.contextmanager
def running_sim(*args: str, timeout: float = 15.0) -> Iterator[tuple[subprocess.Popen[bytes], str]]:
    """``with running_sim("--seed", "3") as (proc, path): ...`` - stopped on exit."""
    proc, path = spawn_sim_process(*args, timeout=timeout)
    try:
        yield proc, path
    finally:
        stop_sim_process(proc)
