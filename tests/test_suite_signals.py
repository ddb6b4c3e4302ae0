"""The suite's children start with the default SIGINT disposition, whatever the suite's own.

The Ctrl-C tests send SIGINT to the processes they start and expect a clean stop.  A suite
launched with SIGINT ignored (``nohup``, a background job of a non-interactive shell) would
hand the ignored disposition to every child; ``tests/conftest.py`` installs a handler instead,
which exec resets to the default.
"""

from __future__ import annotations

import signal
import subprocess
import sys


def test_a_child_process_gets_python_s_keyboard_interrupt_handler() -> None:
    code = (
        "import signal; h = signal.getsignal(signal.SIGINT); "
        "print('default' if h is signal.default_int_handler else repr(h))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "default"
    assert signal.getsignal(signal.SIGINT) is not signal.SIG_IGN
