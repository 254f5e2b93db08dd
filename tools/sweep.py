"""``formation sweep``: a grid of runs over scenario keys, methods and seeds, into one CSV.

Each run is one row of ``results.csv``, written as soon as it is done, so an interrupted sweep
keeps what it finished and a sweep run again skips the rows already there. Runs go on the
reference simulator by default, or as real lockstep launches with ``distributed=True``.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import itertools
import json
import math
import multiprocessing
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agent.errors import FormationError
from world.audit import columns as audit_columns

RESULTS = "results.csv"
LAUNCH_PREFIX = "launch."  # a varied key of this form is an option of formation launch
LAUNCH_KEYS = ("launch.load",)
# The run's outcome as ``simulate --json`` reports it, in this order; run-specific keys
# (wall time, pids, run id) are left out so a distributed row equals a simulated one.
METRICS = ("min_distance", "min_distance_time", "min_distance_pair", "collisions",
           "converged", "convergence_time", "final_formation_error", "shape_error",
           "max_abs_u", "max_abs_u_xy", "max_norm_u", "max_speed", "rvf_switches", "rvf_jumps",
           "u_total_variation", "amax_active_time", "amax_active_agent_time", "steps",
           "agents", "epsilon", "messages_lost", "warnings")


class SweepError(FormationError, ValueError):
    """A bad --vary or output directory; str() is one line."""


@dataclass(frozen=True)
class Vary:
    key: str
    values: tuple[float, ...]


def parse_vary(text: str) -> Vary:
    """KEY=START:STOP:STEP, START to STOP inclusive."""
    key, sep, spec = text.partition("=")
    key = key.strip()
    parts = spec.split(":")
    if not sep or not key or len(parts) != 3:
        raise SweepError(f"--vary {text}: expected KEY=START:STOP:STEP, e.g. "
                         "latency.peer.delay=0:0.3:0.02")
    try:
        start, stop, step = (float(x) for x in parts)
    except ValueError:
        raise SweepError(f"--vary {text}: START, STOP and STEP must be numbers") from None
    if not all(math.isfinite(x) for x in (start, stop, step)):
        raise SweepError(f"--vary {text}: START, STOP and STEP must be finite")
    if step <= 0:
        raise SweepError(f"--vary {text}: STEP must be > 0, got {parts[2]}")
    if stop < start:
        raise SweepError(f"--vary {text}: empty range: STOP {parts[1]} is below START "
                         f"{parts[0]}")
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
    values = tuple(round(start + k * step, 12) for k in range(n))
    return Vary(key, values)


@dataclass(frozen=True)
class Point:
    values: tuple[float, ...]  # one per Vary, in order
    method: str
    seed: int

    def overrides(self, varies: Sequence[Vary]) -> list[str]:
        """The --set values of this point (launch options, ``launch.KEY``, are not)."""
        out = [f"{v.key}={_fmt(x)}" for v, x in zip(varies, self.values, strict=True)
               if not v.key.startswith(LAUNCH_PREFIX)]
        return out + [f"latency.seed={self.seed}"]

    def launch_options(self, varies: Sequence[Vary]) -> list[str]:
        """The options of ``formation launch`` this point varies (``launch.load`` ->
        ``--load X``)."""
        out = []
        for v, x in zip(varies, self.values, strict=True):
            if v.key.startswith(LAUNCH_PREFIX):
                out += [f"--{v.key[len(LAUNCH_PREFIX):]}", _fmt(x)]
        return out

    def key(self) -> tuple[str, ...]:
        return (*(_fmt(x) for x in self.values), self.method, str(self.seed))


def _fmt(x: float) -> str:
    return repr(float(x))


def grid(varies: Sequence[Vary], methods: Sequence[str], seeds: int) -> list[Point]:
    return [Point(tuple(vals), m, s)
            for vals in itertools.product(*(v.values for v in varies))
            for m in methods for s in range(seeds)]


# What a realtime launch adds: deadlines and the real delays measured (p99, in ms).
REALTIME = ("missed_deadline", "late_commands", "overruns", "delay_sense_p99",
            "delay_peer_p99", "delay_actuate_p99")


def header(varies: Sequence[Vary], realtime: bool = False) -> list[str]:
    from world.audit import CHECKS

    return [v.key for v in varies] + ["method", "seed", *METRICS, "audit_verdict",
                                      *(f"audit_{c}" for c in CHECKS),
                                      *(REALTIME if realtime else ())]


def row(point: Point, summary: dict[str, Any], realtime: bool = False) -> list[str]:
    cells = list(point.key())
    for m in METRICS:
        v = summary.get(m)
        cells.append("" if v is None else json.dumps(v) if isinstance(v, list | dict)
                     else str(v))
    cells += [str(v) for v in audit_columns(summary["audit"]).values()]
    if realtime:
        rt = summary.get("realtime", {})
        chans = summary.get("delays", {}).get("channels", {})
        cells += [str(rt.get(k, "")) for k in ("missed_deadline", "late_commands", "overruns")]
        cells += [str(chans.get(ch, {}).get("p99", "")) for ch in ("sense", "peer", "actuate")]
    return cells


# --- running one point -----------------------------------------------------------------------


def run_simulated(config: str, overrides: list[str], method: str) -> dict[str, Any]:
    from world import metrics, scenario, simulator

    sc = scenario.load(config, overrides, method=method)
    return metrics.summarize(simulator.simulate(sc), sc)


def run_distributed(config: str, overrides: list[str], method: str,
                    options: Sequence[str] = ()) -> dict[str, Any]:
    args = [sys.executable, "-m", "tools", "launch", config, "--method", method, "--json",
            "--no-record", *options]
    for o in overrides:
        args += ["--set", o]
    r = subprocess.run(args, capture_output=True, text=True)
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"launch failed (status {r.returncode}): {last}")
    return json.loads(r.stdout)


# --- the sweep ---------------------------------------------------------------------------------


def load_done(path: Path, cols: list[str]) -> set[tuple[str, ...]]:
    if not path.exists():
        return set()
    with open(path, newline="") as f:
        reader = csv.reader(f)
        try:
            got = next(reader)
        except StopIteration:
            return set()
        if got != cols:
            raise SweepError(f"{path}: written by a different sweep (its columns start "
                             f"{', '.join(got[:4])}); use another --out")
        n = cols.index(METRICS[0])  # the varied values, method and seed identify a row
        return {tuple(r[:n]) for r in reader if len(r) == len(cols)}


def sweep(config: str, varies: Sequence[Vary], *, methods: Sequence[str], seeds: int,
          jobs: int, distributed: bool, out: Path, base_overrides: Sequence[str] = (),
          progress: Callable[[int, int, float], None] | None = None,
          mode: str = "lockstep") -> dict[str, Any]:
    """Run every point not already in ``out/results.csv``; returns counts."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / RESULTS
    realtime = distributed and mode == "realtime"
    cols = header(varies, realtime)
    done = load_done(path, cols)
    points = [p for p in grid(varies, methods, seeds) if p.key() not in done]
    total = len(points)
    new_file = not path.exists() or path.stat().st_size == 0
    failures: list[str] = []
    start = time.monotonic()
    run = run_distributed if distributed else run_simulated
    if distributed:
        pool: cf.Executor = cf.ThreadPoolExecutor(max_workers=jobs)
    else:
        pool = cf.ProcessPoolExecutor(max_workers=jobs,
                                      mp_context=multiprocessing.get_context("spawn"))
    finished = 0
    with open(path, "a", newline="") as f:
        writer = csv.writer(f)
        if new_file:
            writer.writerow(cols)
            f.flush()
        def submit(p: Point):
            overrides = [*base_overrides, *p.overrides(varies)]
            if distributed:
                return pool.submit(run, config, overrides, p.method,
                                   ["--mode", mode, *p.launch_options(varies)])
            return pool.submit(run, config, overrides, p.method)

        futures = {submit(p): p for p in points}
        try:
            for fut in cf.as_completed(futures):
                p = futures[fut]
                try:
                    summary = fut.result()
                except Exception as exc:  # one failed point does not stop the sweep
                    failures.append(f"{', '.join(p.overrides(varies))}, {p.method}: {exc}")
                else:
                    writer.writerow(row(p, summary, realtime))
                    f.flush()
                finished += 1
                if progress is not None:
                    progress(finished, total, time.monotonic() - start)
        except KeyboardInterrupt:
            for fut in futures:
                fut.cancel()
            _stop_pool(pool)
            raise
    pool.shutdown(wait=True)
    return {"ran": finished - len(failures), "skipped": len(done), "failed": failures,
            "results": str(path)}


def _stop_pool(pool: cf.Executor) -> None:
    """Stop now: queued points are dropped and worker processes ended (by their pids)."""
    if isinstance(pool, cf.ProcessPoolExecutor):
        for proc in list(getattr(pool, "_processes", {}).values()):
            if proc.is_alive():
                proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
