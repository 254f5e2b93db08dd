"""``formation sweep``: a plan's runs, into one CSV.

Each run is one row of ``results.csv``, written as soon as its chunk is done, so an interrupted
sweep keeps what it finished and a sweep run again skips the rows already there. Runs go on the
batched engine or the reference simulator (tools/sweep/engine.py), in local worker processes
or on a Dask cluster (tools/sweep/cluster.py), or as real launches with ``distributed=True``.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import json
import multiprocessing
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from tools.sweep import cluster as cluster_mod
from tools.sweep.engine import MAX_BATCH, make_chunks, run_chunk
from tools.sweep.grid import METRICS, Point, row
from tools.sweep.plan import Plan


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


def in_grid_order(pl: Plan, order: Sequence[tuple[str, ...]]) -> None:
    """Rewrite results.csv with its rows in ``order`` (the grid's points' keys; rows of no
    such point last), once the sweep is over: they were written as chunks came back, so that
    an interrupted sweep keeps them. The new file replaces the old at once (os.replace)."""
    import os

    n_key = pl.cols.index(METRICS[0])
    with open(pl.path, newline="") as f:
        head, *body = list(csv.reader(f)) or [pl.cols]
    at = {key: k for k, key in enumerate(order)}
    body.sort(key=lambda cells: at.get(tuple(cells[:n_key]), len(at)))
    tmp = pl.path.with_name(pl.path.name + ".sorting")
    try:
        with open(tmp, "w", newline="") as f:
            csv.writer(f).writerows([head, *body])
        os.replace(tmp, pl.path)
    finally:
        tmp.unlink(missing_ok=True)


def _describe(pl: Plan, p: Point) -> str:
    return f"{', '.join(p.overrides(pl.varies))}, {p.method}"


def _run_simulated(pl: Plan, rows: Rows, engine: str, jobs: int, cluster: Any,
                   max_batch: int) -> None:
    by_key = {p.key(): p for p in pl.points}
    keys, scenarios = [], []
    for p, sc in zip(pl.points, pl.scenarios, strict=True):
        if isinstance(sc, str):
            rows.fail(f"{_describe(pl, p)}: {sc}", 1)
        else:
            keys.append(p.key())
            scenarios.append(sc)
    if cluster is not None:
        n_slots = cluster_mod.slots(cluster)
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
        cluster_mod.run_chunks(cluster, chunks, max_batch, done)
    else:
        _run_chunks_locally(chunks, jobs, max_batch, done)


def _run_chunks_locally(chunks, jobs: int, max_batch: int, done) -> None:
    """The chunks on ``jobs`` worker processes (spawn: a forked child would inherit the
    parent's state), each result handed to ``done`` as it comes back."""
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
