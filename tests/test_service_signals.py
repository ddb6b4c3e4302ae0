"""A signal that lands while the main thread is inside ``Event.wait`` stops a service.

The services wait on a ``threading.Event`` in their main thread and set it from their signal
handlers.  A handler runs in the main thread between two bytecodes, so it can run while that
thread holds the event's own (non-reentrant) lock inside ``wait()``: calling ``set()`` there
waits for the lock for ever.  This was a candidate cause of one ``replay`` that ignored its
Ctrl-C for 30 s in a loaded run of the suite.  The scenario is made deterministic here: the
child takes the event's lock as ``Event.wait`` does, sends itself the signal, and runs a few
bytecodes, so the handler runs inside that window.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHILD = r"""
import os, signal, sys, threading
from services import _bus
stop = threading.Event()
if sys.argv[1] == "naive":
    signal.signal(signal.SIGTERM, lambda *_: stop.set())  # the pattern the services had
else:
    _bus.stop_on_signals(stop, signal.SIGTERM)
with stop._cond:  # what Event.wait holds between its check of the flag and its wait
    os.kill(os.getpid(), signal.SIGTERM)
    for _ in range(1000):  # bytecodes: the handler runs here, inside the window
        pass
print("stopped" if stop.wait(5) else "not stopped", flush=True)
"""


def _child(pattern: str, timeout: float) -> str | None:
    """The child's output, or None if it hung for ``timeout`` s (then it is killed)."""
    proc = subprocess.Popen([sys.executable, "-c", CHILD, pattern], cwd=REPO,
                            stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate(timeout=10)
        return None
    return out


def test_stop_on_signals_stops_even_inside_the_events_own_lock() -> None:
    assert _child("helper", timeout=30) == "stopped\n"


def test_setting_the_event_in_the_handler_itself_hangs_there() -> None:
    # the reason for the helper: the same scenario with the naive handler never finishes
    assert _child("naive", timeout=2) is None
