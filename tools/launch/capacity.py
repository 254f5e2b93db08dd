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


# What a realtime run needs of the CPUs, per step: the world's share grows with N, each agent
# process costs its session's threads and wake-ups whatever it hosts, each agent its loop and
# messages. Fitted to lockstep launches of ten agents and swarm_50 at K = 1, 5, 10, 25, 50
# agents a process (bench/bench_hosts.py, docs/performance.md "Agent hosts"): CPU ms per step.
WORLD_MS = (0.5, 0.16)  # world: a + b N
PROCESS_MS = 0.65  # per agent process
AGENT_MS = 0.30  # per agent
HEADROOM = 0.75  # of the cores: a realtime step must leave room for the late ones to catch up


def realtime_cores(n: int, per_process: int, dt: float) -> float:
    """CPUs a realtime run of n agents, ``per_process`` to a process, needs at 1/dt Hz."""
    processes = -(-n // per_process)
    ms = WORLD_MS[0] + WORLD_MS[1] * n + PROCESS_MS * processes + AGENT_MS * n
    return ms / 1000.0 / dt


def cores() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def realtime_advice(n: int, per_process: int, dt: float, have: int) -> str | None:
    """What to say before a realtime run that ``have`` CPUs cannot carry (None: they can)."""
    need = realtime_cores(n, per_process, dt)
    room = HEADROOM * have
    if need <= room:
        return None
    hz = f"{1 / dt:g} Hz"
    how = "one process per agent" if per_process == 1 else f"{per_process} agents a process"
    said = (f"realtime at {hz}: {n} agents at {how} need about {need:.1f} CPUs (measured "
            f"costs), this machine has {have}: steps will be late")
    fits = [k for k in range(per_process + 1, n + 1) if realtime_cores(n, k, dt) <= room]
    if fits:
        k = fits[0]
        return said + (f"; --agents-per-process {k} would need about "
                       f"{realtime_cores(n, k, dt):.1f}")
    return said + (f"; no packing fits: all {n} in one process would still need about "
                   f"{realtime_cores(n, n, dt):.1f} (fewer agents, a longer dt or more CPUs)")
