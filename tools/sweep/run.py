"""``formation sweep``: a grid of runs over scenario keys, methods and seeds, into one CSV.

Each run is one row of ``results.csv``, written as soon as its chunk is done, so an interrupted
sweep keeps what it finished and a sweep run again skips the rows already there. Runs go on the
batched engine or the reference simulator (tools/sweep_engine.py), in local worker processes
or on a Dask cluster (tools/sweep_cluster.py), or as real launches with ``distributed=True``.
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


def metric_cells(summary: dict[str, Any]) -> list[str]:
    """A run's cells after its key: every metric of ``METRICS``, then the audit's columns."""
    cells = []
    for m in METRICS:
        v = summary.get(m)
        cells.append("" if v is None else json.dumps(v) if isinstance(v, list | dict)
                     else str(v))
    return cells + [str(v) for v in audit_columns(summary["audit"]).values()]


def row(point: Point, summary: dict[str, Any], realtime: bool = False) -> list[str]:
    cells = [*point.key(), *metric_cells(summary)]
    if realtime:
        rt = summary.get("realtime", {})
        chans = summary.get("delays", {}).get("channels", {})
        cells += [str(rt.get(k, "")) for k in ("missed_deadline", "late_commands", "overruns")]
        cells += [str(chans.get(ch, {}).get("p99", "")) for ch in ("sense", "peer", "actuate")]
    return cells


# --- the plan: which points are left, as scenarios ------------------------------------------


@dataclass
class Plan:
    """A sweep before it runs: the CSV's columns, the points already in it and the ones left
    (with their scenarios, for a simulated sweep)."""

    config: str
    varies: Sequence[Vary]
    base_overrides: Sequence[str]
    path: Path
    cols: list[str]
    done: set[tuple[str, ...]]
    points: list[Point]  # left to run, in grid order
    scenarios: list[Any]  # Scenario, or a ScenarioError message (str); empty when distributed
    realtime: bool


def plan(config: str, varies: Sequence[Vary], *, methods: Sequence[str], seeds: int,
         out: Path, base_overrides: Sequence[str] = (), distributed: bool = False,
         mode: str = "lockstep") -> Plan:
    out.mkdir(parents=True, exist_ok=True)
    path = out / RESULTS
    realtime = distributed and mode == "realtime"
    cols = header(varies, realtime)
    done = load_done(path, cols)
    points = [p for p in grid(varies, methods, seeds) if p.key() not in done]
    scenarios = [] if distributed else load_scenarios(config, base_overrides, varies, points)
    return Plan(config, varies, base_overrides, path, cols, done, points, scenarios, realtime)


def load_scenarios(config: str, base_overrides: Sequence[str], varies: Sequence[Vary],
                   points: Sequence[Point]) -> list[Any]:
    """Each point's Scenario (a point whose combination of values is invalid gets the error's
    line instead). The file is read once: a 4000-point grid loads in seconds."""
    from world import scenario

    if not points:
        return []
    data, where = scenario.read(config)  # as formation simulate reads it
    out: list[Any] = []
    for p in points:
        try:
            out.append(scenario.from_data(data, [*base_overrides, *p.overrides(varies)],
                                          p.method, where=where,
                                          default_name=Path(config).stem))
        except scenario.ScenarioError as exc:
            out.append(str(exc))
    return out


def choose_engine(requested: str, pl: Plan, distributed: bool) -> tuple[str, str | None]:
    """The engine a sweep runs on (``launch``, ``batch`` or ``reference``) and, when ``auto``
    fell back to the reference, the line saying why. ``--engine batch`` on a grid the batched
    engine cannot run is a SweepError."""
    from tools.sweep_engine import why_not_batch

    if distributed:
        if requested == "batch":
            raise SweepError("--engine batch: --distributed runs real launches, not an engine; "
                             "drop one of them")
        return "launch", None
    if requested == "reference":
        return "reference", None
    runnable = [sc for sc in pl.scenarios if not isinstance(sc, str)]
    why = why_not_batch(runnable) if runnable else None
    if why is None:
        return "batch", None
    if requested == "batch":
        raise SweepError(f"--engine batch: the batched engine cannot run this grid: {why}")
    return "reference", f"sweep: on the reference simulator: the batched engine cannot run " \
        f"this grid: {why}"


# --- running ---------------------------------------------------------------------------------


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


Progress = Callable[[int, int, float], None]


class Rows:
    """results.csv, open for appending: each run's row written once (a chunk a cluster ran
    twice, after losing a worker, adds nothing the second time) and flushed at once."""

    def __init__(self, pl: Plan, progress: Progress | None) -> None:
        new_file = not pl.path.exists() or pl.path.stat().st_size == 0
        self.file = open(pl.path, "a", newline="")
        self.writer = csv.writer(self.file)
        if new_file:
            self.writer.writerow(pl.cols)
            self.file.flush()
        self.n_key = pl.cols.index(METRICS[0])
        self.written: set[tuple[str, ...]] = set()
        self.failures: list[str] = []
        self.finished = 0  # runs written or failed
        self.total = len(pl.points)
        self.progress = progress
        self.start = time.monotonic()

    def write(self, cells: list[str]) -> None:
        key = tuple(cells[:self.n_key])
        if key not in self.written:
            self.written.add(key)
            self.writer.writerow(cells)
            self.finished += 1

    def fail(self, what: str, runs: int) -> None:
        self.failures.append(what)
        self.finished += runs

    def chunk_done(self) -> None:
        """A chunk's rows are in: flush them and move the bar."""
        self.file.flush()
        if self.progress is not None:
            self.progress(self.finished, self.total, time.monotonic() - self.start)

    def close(self) -> None:
        self.file.close()


def sweep(pl: Plan, *, engine: str, jobs: int, progress: Progress | None = None,
          mode: str = "lockstep", cluster: Any = None, max_batch: int | None = None
          ) -> dict[str, Any]:
    """Run every point of the plan not already in its results.csv, on ``engine`` (see
    choose_engine), locally with ``jobs`` processes or on a Dask ``cluster`` (a Client);
    returns counts."""
    from tools.sweep_engine import MAX_BATCH

    rows = Rows(pl, progress)
    try:
        if engine == "launch":
            _run_launches(pl, rows, jobs, mode)
        else:
            _run_simulated(pl, rows, engine, jobs, cluster, max_batch or MAX_BATCH)
    finally:
        rows.close()
    return {"ran": len(rows.written), "skipped": len(pl.done), "failed": rows.failures,
            "failed_runs": rows.finished - len(rows.written), "results": str(pl.path)}


def _describe(pl: Plan, p: Point) -> str:
    return f"{', '.join(p.overrides(pl.varies))}, {p.method}"


def _run_simulated(pl: Plan, rows: Rows, engine: str, jobs: int, cluster: Any,
                   max_batch: int) -> None:
    from tools.sweep_engine import make_chunks

    by_key = {p.key(): p for p in pl.points}
    keys, scenarios = [], []
    for p, sc in zip(pl.points, pl.scenarios, strict=True):
        if isinstance(sc, str):
            rows.fail(f"{_describe(pl, p)}: {sc}", 1)
        else:
            keys.append(p.key())
            scenarios.append(sc)
    if cluster is not None:
        from tools.sweep_cluster import slots
        n_slots = slots(cluster)
    else:
        n_slots = jobs
    chunks = make_chunks(keys, scenarios, engine, slots=n_slots, max_batch=max_batch)

    def done(chunk, result) -> None:
        if isinstance(result, BaseException):
            first = _describe(pl, by_key[chunk.keys[0]])
            what = first if len(chunk.keys) == 1 else \
                f"{len(chunk.keys)} runs of one chunk ({first} and others)"
            rows.fail(f"{what}: {result}", len(chunk.keys))
        else:
            for key, cells in zip(chunk.keys, result, strict=True):
                if isinstance(cells, str):  # this run failed, the chunk's others did not
                    rows.fail(f"{_describe(pl, by_key[key])}: {cells}", 1)
                else:
                    rows.write(cells)
        rows.chunk_done()

    if cluster is not None:
        from tools.sweep_cluster import run_chunks
        run_chunks(cluster, chunks, max_batch, done)
    else:
        _run_chunks_locally(chunks, jobs, max_batch, done)


def _run_chunks_locally(chunks, jobs: int, max_batch: int, done) -> None:
    """The chunks on ``jobs`` worker processes (spawn: a forked child would inherit the
    parent's state), each result handed to ``done`` as it comes back."""
    from tools.sweep_engine import run_chunk

    pool = cf.ProcessPoolExecutor(max_workers=jobs,
                                  mp_context=multiprocessing.get_context("spawn"))
    futures = {pool.submit(run_chunk, c, max_batch): c for c in chunks}

    def handle(fut: cf.Future) -> None:
        exc = fut.exception()
        done(futures[fut], exc if exc is not None else fut.result())

    _drain(pool, futures, handle)


def _run_launches(pl: Plan, rows: Rows, jobs: int, mode: str) -> None:
    """Each point as a real ``formation launch`` (a child process), ``jobs`` at a time."""
    pool = cf.ThreadPoolExecutor(max_workers=jobs)
    futures = {}
    for p in pl.points:
        overrides = [*pl.base_overrides, *p.overrides(pl.varies)]
        futures[pool.submit(run_distributed, pl.config, overrides, p.method,
                            ["--mode", mode, *p.launch_options(pl.varies)])] = p

    def handle(fut: cf.Future) -> None:
        p = futures[fut]
        try:
            summary = fut.result()
        except Exception as exc:  # one failed point does not stop the sweep
            rows.fail(f"{_describe(pl, p)}: {exc}", 1)
        else:
            rows.write(row(p, summary, pl.realtime))
        rows.chunk_done()

    _drain(pool, futures, handle)


def _drain(pool: cf.Executor, futures, handle) -> None:
    """Hand each future to ``handle`` as it finishes; Ctrl-C stops the pool at once."""
    try:
        for fut in cf.as_completed(futures):
            handle(fut)
    except KeyboardInterrupt:
        for fut in futures:
            fut.cancel()
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def _stop_pool(pool: cf.Executor) -> None:
    """Stop now: queued points are dropped and worker processes ended (by their pids)."""
    if isinstance(pool, cf.ProcessPoolExecutor):
        for proc in list(getattr(pool, "_processes", {}).values()):
            if proc.is_alive():
                proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
