"""Load as a controlled variable: busy processes that keep a chosen share of the CPUs busy
for as long as a run lasts (``formation launch --load X``).

X is in CPUs: 1.5 is one process busy all the time and one busy half of each 10 ms period.
They are children of the launcher like the world and the agents (stopped with the run, by
pid; they end by themselves if the launcher dies: agent/lifeline.py), and they only burn
CPU: no memory, no I/O, no network.
"""

from __future__ import annotations

import math
import os
import sys
import time

PERIOD = 0.01  # [s] of one busy/idle cycle of a partly busy process
MAX_PER_CPU = 4.0  # more than this many CPUs' worth per CPU of the machine is refused


def shares(load: float) -> list[float]:
    """The busy share of each process for a load of ``load`` CPUs."""
    whole = int(math.floor(load))
    rest = load - whole
    return [1.0] * whole + ([round(rest, 6)] if rest > 1e-9 else [])


def check(load: float) -> str | None:
    """Why ``load`` cannot be used (one line), or None."""
    cpus = os.cpu_count() or 1
    if not math.isfinite(load) or load < 0:
        return f"must be a number of CPUs >= 0, got {load!r}"
    if load > MAX_PER_CPU * cpus:
        return (f"{load:g} CPUs of load on a machine with {cpus}: at most "
                f"{MAX_PER_CPU * cpus:g}")
    return None


def burn(share: float) -> None:
    """Keep one CPU busy ``share`` of the time, until killed."""
    from agent.lifeline import bind_to_parent

    bind_to_parent()
    busy = PERIOD * share
    while True:
        start = time.perf_counter()
        while time.perf_counter() - start < busy:
            pass
        if share < 1.0:
            time.sleep(max(PERIOD - (time.perf_counter() - start), 0.0))


if __name__ == "__main__":
    burn(float(sys.argv[1]))
