"""Benchmark: the batched engine (world/batch/) against the reference simulator's sweep, on
the ten-agent paper scenario (60 s, 6000 steps) with jitter and loss on the peer channel
(issue 14). Not a test: run it and read the table.

    python bench/bench_batch.py [--quick] [--wait-quiet 60]

In one run:
- the baseline: ``formation sweep`` (reference simulator) over a grid of peer delays x
  methods, with 1 and 2 jobs;
- the batched engine: ``summarize_batch`` on the same kind of points (peer delay, method,
  seed all varying within a batch), B = 250 and 1000 runs per batch, in 1 and 2 worker
  processes (spawned; each loads its own scenarios, as a sweep's workers do), with each
  worker's peak resident memory;
- runs per second, the projected wall time of a 4000-run map (20 delays x 20 epsilons x 5
  seeds x 2 methods, the issue's example) and the targets: >= 50 runs/s on two cores, a
  4000-run map in under 2 minutes.

``--quick`` simulates 10 s instead of 60 s (the rates are then per 60 s-equivalent run:
divided by 6), for a check that the script works, not for the docs.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import multiprocessing
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from machine import busy_seconds, cpu_model, git_state, own_seconds, quiet_start  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TEN = ROOT / "configs" / "paper_ten_agents.toml"
BASE = ["latency.peer.jitter=0.02", "latency.peer.loss=0.05"]
MAP_RUNS = 4000


def point(n: int, duration: float) -> tuple[list[str], str]:
    """The n-th point of a delay x seed x method grid: (overrides, method)."""
    delay = 0.02 * (n % 16)
    return ([*BASE, f"latency.peer.delay={delay:.2f}", f"latency.seed={n // 32}",
             f"scenario.duration={duration:g}"], ("rvf", "rpa")[(n // 16) % 2])


def batch_worker(first: int, count: int, duration: float, max_batch: int
                 ) -> tuple[int, int, float]:
    """One worker's share: load its scenarios and summarize them; (runs, peak RSS in kB,
    CPU seconds it used)."""
    from world import scenario
    from world.batch import summarize_batch

    c0 = time.process_time()
    scs = [scenario.load(TEN, ov, method=m)
           for ov, m in (point(n, duration) for n in range(first, first + count))]
    out = summarize_batch(scs, max_batch=max_batch)
    assert len(out) == count and all("audit" in s for s in out)
    return count, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, \
        time.process_time() - c0


def batch_rate(b: int, workers: int, duration: float) -> dict:
    """Runs per second of ``workers`` fresh processes, each summarizing one batch of b."""
    ctx = multiprocessing.get_context("spawn")
    b0, o0, t0 = busy_seconds(), own_seconds(), time.perf_counter()
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futs = [pool.submit(batch_worker, w * b, b, duration, b) for w in range(workers)]
        results = [f.result() for f in futs]
    wall = time.perf_counter() - t0
    others = (busy_seconds() - b0 - (own_seconds() - o0)) / wall
    runs = sum(r for r, _, _ in results)
    return {"runs": runs, "wall": wall, "rss_mb": max(m for _, m, _ in results) / 1024,
            "others": others, "cpu": sum(c for _, _, c in results)}


def sweep_rate(jobs: int, duration: float, delays: str) -> dict:
    """Runs per second of ``formation sweep`` (reference simulator) with ``jobs`` jobs."""
    out = Path(tempfile.mkdtemp(prefix="bench-batch-"))
    try:
        b0, o0, t0 = busy_seconds(), own_seconds(), time.perf_counter()
        c0 = _children_cpu()
        r = subprocess.run(
            [sys.executable, "-m", "tools", "sweep", str(TEN), "--vary",
             f"latency.peer.delay={delays}", "--methods", "rvf,rpa", "--seeds", "1",
             "--jobs", str(jobs), *(x for o in BASE for x in ("--set", o)),
             "--set", f"scenario.duration={duration:g}", "--out", str(out)],
            capture_output=True, text=True, cwd=ROOT,
            env={**os.environ, "PYTHONPATH": str(ROOT)})
        wall = time.perf_counter() - t0
        others = (busy_seconds() - b0 - (own_seconds() - o0)) / wall
        if r.returncode != 0:
            sys.exit(f"sweep failed: {(r.stderr.strip().splitlines() or ['?'])[-1]}")
        runs = sum(1 for _ in open(out / "results.csv")) - 1
        return {"runs": runs, "wall": wall, "others": others, "cpu": _children_cpu() - c0}
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _children_cpu() -> float:
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return c.ru_utime + c.ru_stime


def _row(what: str, b, procs: int, r: dict, scale: float, ref: dict) -> float:
    """Print one row as soon as it is measured; returns its runs/s (per 60 s run)."""
    rate = r["runs"] / r["wall"] / scale
    ref.setdefault(procs, rate)
    cpu_ms = 1000 * r["cpu"] * scale / r["runs"]
    rss = f"{r['rss_mb']:.0f}" if "rss_mb" in r else ""
    flag = "*" if r["others"] > 0.1 else ""
    print(f"{what:<28} {b!s:>5} {procs:>5} {r['runs']:>5} {r['wall']:>9.1f} {rate:>7.2f} "
          f"{rate / ref[procs]:>6.1f} {MAP_RUNS / rate:>13.0f} {rss:>13} {cpu_ms:>8.0f} "
          f"{2000 / cpu_ms:>9.1f} {r['others']:>5.2f}{flag}", flush=True)
    return rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="10 s of sim time instead of 60 s")
    ap.add_argument("--wait-quiet", type=float, default=30.0,
                    help="seconds to wait for a quiet machine before starting")
    ap.add_argument("--batches", default="250,1000", help="batch sizes B")
    a = ap.parse_args()
    duration = 10.0 if a.quick else 60.0
    scale = 60.0 / duration  # rates below are per 60 s run
    print(f"python {platform.python_version()}, {os.cpu_count()} cores, {cpu_model()}; "
          f"formation-lab {git_state()}; {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}")
    quiet_start(a.wait_quiet)
    print(f"uptime: {subprocess.run(['uptime'], capture_output=True, text=True).stdout.strip()}")
    print(f"ten-agent paper scenario, {duration:g} s of sim ({int(duration / 0.01)} steps), "
          f"peer jitter 0.02 s and loss 0.05, peer delay 0 to 0.3 s, rvf and rpa"
          + (" (--quick: rates are per 60 s run, divided by 6)" if a.quick else ""))
    print(f"\n{'what':<28} {'B':>5} {'procs':>5} {'runs':>5} {'wall [s]':>9} {'runs/s':>7} "
          f"{'x ref':>6} {'4000 runs [s]':>13} {'peak RSS [MB]':>13} {'CPU ms':>8} "
          f"{'2 cores/s':>9} {'others':>6}")
    ref: dict[int, float] = {}
    for jobs in (1, 2):
        r = sweep_rate(jobs, duration, "0:0.06:0.02" if jobs == 1 else "0:0.14:0.02")
        _row(f"reference sweep, {jobs} job{'s' * (jobs > 1)}", "", jobs, r, scale, ref)
    best = 0.0
    for b in (int(x) for x in a.batches.split(",")):
        for workers in (1, 2):
            rate = _row(f"batched engine, B = {b}", b, workers,
                        batch_rate(b, workers, duration), scale, ref)
            if workers == 2:
                best = max(best, rate)
    print("(runs/s and the 4000-run time are per 60 s ten-agent run; CPU ms: CPU time per run "
          "of the sweep's or the workers' processes; 2 cores/s: the runs/s that CPU time per "
          "run gives on two whole cores; others: cores other processes used meanwhile, * "
          "above 0.1)")
    print(f"\ntargets: >= 50 runs/s on two cores: {best:.1f} -> "
          f"{'met' if best >= 50 else 'NOT met'}; a 4000-run map in under 2 minutes: "
          f"{MAP_RUNS / best:.0f} s -> {'met' if MAP_RUNS / best < 120 else 'NOT met'}")
    print(f"uptime at the end: "
          f"{subprocess.run(['uptime'], capture_output=True, text=True).stdout.strip()}")


if __name__ == "__main__":
    main()
