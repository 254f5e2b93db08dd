"""What the benchmarks say about the machine they ran on (shared by the bench scripts)."""

from __future__ import annotations

import os
import platform
import resource
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TICK = os.sysconf("SC_CLK_TCK")


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def busy_seconds() -> float:
    """CPU seconds the whole machine has been busy (every process's), from /proc/stat."""
    vals = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:8]]
    return (sum(vals) - vals[3] - vals[4]) / TICK


def speed_probe() -> float:
    """Milliseconds for a fixed pure-Python loop (best of 3): this VM's speed drifts, so the
    reader can compare runs made at different times."""
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        s = 0
        for i in range(1_000_000):
            s += i * i
        best = min(best, time.perf_counter() - t0)
    return 1000 * best


def git_state() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, cwd=ROOT).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, cwd=ROOT).stdout.splitlines()
    except OSError:
        return "unknown"
    # changes to the benchmarks and the docs do not change what is measured
    dirty = [ln for ln in status if not ln[3:].startswith(("bench/", "docs/"))]
    return f"{head or 'unknown'}{' with uncommitted changes' if dirty else ''}"


def own_seconds() -> float:
    """CPU seconds of this process and of every child it has waited for."""
    s = resource.getrusage(resource.RUSAGE_SELF)
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def wait_quiet(max_wait: float, threshold: float = 0.10) -> tuple[float, float]:
    """Wait (up to ``max_wait`` s) until other processes use under ``threshold`` of the CPUs
    over 2 s. Returns (seconds waited, the last busy share seen)."""
    t0 = time.monotonic()
    while True:
        b0, o0 = busy_seconds(), own_seconds()
        time.sleep(2.0)
        share = (busy_seconds() - b0 - (own_seconds() - o0)) / (2.0 * (os.cpu_count() or 1))
        waited = time.monotonic() - t0
        if share < threshold or waited >= max_wait:
            return waited, share


def quiet_start(max_wait: float) -> float:
    """Wait for a quiet machine, print how quiet it was and the speed probe; return it."""
    waited, share = wait_quiet(max_wait)
    print(f"other processes used {100 * share:.0f}% of the CPUs before the start (waited "
          f"{waited:.0f} s for a quiet machine); load average {os.getloadavg()[0]:.2f}")
    probe = speed_probe()
    print(f"speed probe (fixed pure-Python loop, lower is faster): {probe:.0f} ms")
    return probe
