"""What the benchmarks say about the machine they ran on (shared by the bench scripts)."""

from __future__ import annotations

import os
import platform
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
