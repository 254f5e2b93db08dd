"""Benchmark: a sweep of 2 methods x 16 peer delays x 5 seeds on the ten-agent scenario, wall
time with 1 and 2 jobs on the reference simulator and on the batched engine. Not a test: run
it and read the table.

    python bench/bench_sweep.py [--quick] [--engines reference,batch] [--batch-seeds N]

The baseline, measured in the same run, is one simulated run of the same scenario alone on
the reference simulator: ``ideal`` is that time times the number of runs divided by the
jobs (perfect scaling of the reference), and ``speed-up`` is ideal / wall, the efficiency for
the reference and how many times faster than perfect reference scaling for the batched
engine. ``--batch-seeds`` gives the batched engine's sweep more seeds (a bigger sweep, so
that its seconds are not all start-up).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEN = ROOT / "configs" / "paper_ten_agents.toml"


def one_run_seconds() -> float:
    sys.path.insert(0, str(ROOT))
    from world import scenario, simulator

    sc = scenario.load(TEN, ["latency.peer.jitter=0.02", "latency.peer.loss=0.05",
                             "latency.peer.delay=0.1"])
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        simulator.simulate(sc)
        best = min(best, time.perf_counter() - t0)
    return best


def sweep_seconds(jobs: int, delays: str, seeds: int, engine: str) -> tuple[float, int]:
    out = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    try:
        t0 = time.perf_counter()
        r = subprocess.run(
            [sys.executable, "-m", "tools", "sweep", str(TEN), "--vary",
             f"latency.peer.delay={delays}", "--methods", "rvf,rpa", "--seeds", str(seeds),
             "--jobs", str(jobs), "--engine", engine, "--set", "latency.peer.jitter=0.02", "--set",
             "latency.peer.loss=0.05", "--out", str(out)],
            capture_output=True, text=True, cwd=ROOT,
            env={**os.environ, "PYTHONPATH": str(ROOT)})
        elapsed = time.perf_counter() - t0
        if r.returncode != 0:
            sys.exit(f"sweep failed: {r.stderr.strip().splitlines()[-1]}")
        rows = sum(1 for _ in open(out / "results.csv")) - 1
        return elapsed, rows
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="4 delays x 2 seeds instead")
    ap.add_argument("--engines", default="reference,batch",
                    help="comma-separated: reference, batch (default both)")
    ap.add_argument("--batch-seeds", type=int, default=None, metavar="N",
                    help="seeds of the batched engine's sweep (default: the reference's)")
    a = ap.parse_args()
    delays, seeds = ("0:0.15:0.05", 2) if a.quick else ("0:0.3:0.02", 5)
    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                if ln.startswith("model name")), platform.processor())
    print(f"python {platform.python_version()}, {os.cpu_count()} cores, {cpu}, "
          f"load {os.getloadavg()[0]:.1f}")
    single = one_run_seconds()
    print(f"baseline: one ten-agent run (60 s sim, 6000 steps) on the simulator: {single:.2f} s")
    print(f"{'engine':>9} {'jobs':>4} {'runs':>5} {'wall [s]':>9} {'runs/s':>7} "
          f"{'ideal [s]':>9} {'speed-up':>8}")
    for engine in a.engines.split(","):
        n_seeds = a.batch_seeds or seeds if engine == "batch" else seeds
        for jobs in (1, 2):
            wall, runs = sweep_seconds(jobs, delays, n_seeds, engine)
            ideal = single * runs / jobs
            print(f"{engine:>9} {jobs:>4} {runs:>5} {wall:>9.1f} {runs / wall:>7.2f} "
                  f"{ideal:>9.1f} {ideal / wall:>8.0%}")
    print(f"load at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
