"""How many agent processes this machine holds: the launcher refuses more, in one line.

Measured on a 50-agent lockstep run (docs/performance.md): an agent process is about 30 MB
resident, of which about 12 MB are its own (proportional set size); the rest is the Zenoh and
Python libraries' pages, which every agent shares. Each agent runs about 12 threads. The cap
keeps a margin on both: 20 MB of memory and 16 threads per agent, plus what the world, the
recorder and the launcher need.
"""

from __future__ import annotations

import os
from pathlib import Path

from world.options import meminfo_mb

AGENT_MB = 20.0
AGENT_THREADS = 16
BASE_MB = 400.0  # world, recorder, launcher, and room for the rest of the machine


def _int_file(path: str) -> int | None:
    try:
        return int(Path(path).read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def max_agents() -> tuple[int, str]:
    """The most agents a launch may start here, and what limits it (one phrase)."""
    limits = []
    mem = meminfo_mb("MemAvailable")
    if mem is not None:
        limits.append((int((mem - BASE_MB) // AGENT_MB),
                       f"{mem / 1024:.1f} GB of memory available at {AGENT_MB:g} MB per agent"))
    for path in ("/proc/sys/kernel/threads-max", "/proc/sys/kernel/pid_max"):
        n = _int_file(path)
        if n is not None:
            limits.append((n // AGENT_THREADS - 16, f"{path} = {n} at {AGENT_THREADS} threads "
                           "per agent"))
    if not limits:
        return os.cpu_count() * 1000 if os.cpu_count() else 1000, "no limits readable"
    n, why = min(limits)
    return max(n, 0), why
