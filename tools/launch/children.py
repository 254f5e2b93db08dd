"""Two small things every supervisor of child processes needs: a signal to a child that may
have ended already, and a thread's loop that hands a child's output on line by line. The
launcher (supervisor.py) and the conformance kit (tools/conformance/kit.py) share them."""

from __future__ import annotations

import os
import queue
import subprocess


def signal_child(proc: subprocess.Popen, sig: int) -> None:
    """Send ``sig`` to ``proc`` by its pid; one that has ended already is left alone."""
    try:
        os.kill(proc.pid, sig)
    except ProcessLookupError:
        pass


def pump_lines(stream, out: queue.Queue) -> None:
    """Put each line of ``stream`` on ``out``, then None at its end (a reader thread's body)."""
    for line in stream:
        out.put(line)
    out.put(None)
