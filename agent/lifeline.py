"""A process that ``formation launch`` started ends when the launcher does, however it ends.

The launcher puts its pid in the environment (``FORMATION_PARENT``). The child asks the kernel
for SIGTERM when its parent dies (``prctl(PR_SET_PDEATHSIG)``, Linux), which unwinds it like
Ctrl-C: sessions closed, one line on stderr, no traceback. If the launcher is already gone
when the child starts, the child does not start at all.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import time

ENV = "FORMATION_PARENT"
_PR_SET_PDEATHSIG = 1
_resumed: list[float] = []  # monotonic times this process was continued after a stop


def watch_stops() -> None:
    """Note when the process is continued (SIGCONT) after being stopped (SIGSTOP, Ctrl-Z):
    its links may have expired meanwhile, and it should say so rather than blame others."""
    def on_continue(signum, frame) -> None:
        _resumed.append(time.monotonic())

    signal.signal(signal.SIGCONT, on_continue)


def resumed_within(seconds: float) -> bool:
    """Whether the process was continued after a stop within the last ``seconds``."""
    return bool(_resumed) and time.monotonic() - _resumed[-1] <= seconds


def bind_to_parent() -> None:
    pid = os.environ.get(ENV)
    if not pid:
        return  # started by hand
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError, ValueError):  # not Linux: the launcher's SIGTERM still works
        pass
    try:
        if os.getppid() != int(pid):  # it died before we could ask: nothing to take part in
            sys.exit(143)
    except ValueError:
        return
