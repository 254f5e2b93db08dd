"""Which engine runs a sweep's points, how the points are cut into chunks, and the work of one
chunk (the function a worker process or a Dask worker runs).

Two engines give the same summaries: the reference simulator (``world.simulator``, one run at
a time) and the batched engine (``world.batch``, many runs of one shape stepped as arrays).
A chunk is a list of scenarios of one shape, at most ``max_batch`` of them, that one worker
runs in one call; with the reference engine a chunk is one run, so rows still come back one
by one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from tools.sweep.grid import Chunk, metric_cells
from world import batch
from world.scenario import Scenario

MAX_BATCH = batch.MAX_BATCH  # runs one chunk steps at once


shape = batch.shape  # what the runs of one chunk share


def why_not_batch(scenarios: Sequence[Scenario]) -> str | None:
    """None when the batched engine can run every scenario (shape by shape), else one line."""
    for group in group_by_shape(range(len(scenarios)), scenarios).values():
        why = batch.batchable([scenarios[i] for i in group])
        if why is not None:
            return why
    return None


def group_by_shape(indices, scenarios: Sequence[Scenario]) -> dict[tuple, list[int]]:
    groups: dict[tuple, list[int]] = {}
    for i in indices:
        groups.setdefault(shape(scenarios[i]), []).append(i)
    return groups


def make_chunks(keys: Sequence[tuple[str, ...]], scenarios: Sequence[Scenario], engine: str,
                *, slots: int, max_batch: int = MAX_BATCH) -> list[Chunk]:
    """Cut the runs into chunks: one run each for the reference engine; for the batched one,
    runs of one shape, at most ``max_batch``, and small enough to give each of the ``slots``
    workers a share (a sweep of 40 runs on 2 workers is two chunks of 20, not one of 40)."""
    if engine == "reference":
        return [Chunk(i, engine, (k,), (sc,)) for i, (k, sc) in
                enumerate(zip(keys, scenarios, strict=True))]
    chunks: list[Chunk] = []
    for group in group_by_shape(range(len(scenarios)), scenarios).values():
        size = max(1, min(max_batch, math.ceil(len(group) / max(1, slots))))
        for start in range(0, len(group), size):
            part = group[start:start + size]
            chunks.append(Chunk(len(chunks), engine, tuple(keys[i] for i in part),
                                tuple(scenarios[i] for i in part)))
    return chunks


# --- in the worker ------------------------------------------------------------------------


def run_chunk(chunk: Chunk, max_batch: int = MAX_BATCH) -> list[list[str] | str]:
    """For each run of the chunk, in the chunk's order, its CSV row, or the one line saying
    why it failed. A chunk is at most one batch, so its runs finish together and the sweep
    counts them as the chunk comes back."""
    out = []
    for key, s in zip(chunk.keys, _summaries(list(chunk.scenarios), chunk.engine, max_batch),
                      strict=True):
        out.append(s if isinstance(s, str) else [*key, *metric_cells(s)])
    return out


def _summaries(scenarios: list[Scenario], engine: str, max_batch: int) -> list[dict | str]:
    """The summaries, or a run's error line where it failed. A run whose state stops being
    finite fails a whole batch (world.batch raises the reference's StateNotFinite once it has
    run); the batch is then halved until the runs that fly apart stand alone, so they fail
    as they would on the reference and the others keep their rows (about three times the
    chunk's work when one run flies apart: B + B + B/2 + ...)."""
    from world.step import StateNotFinite

    if engine == "reference":
        out: list[dict | str] = []
        for sc in scenarios:
            try:
                out += summarize([sc], engine)
            except StateNotFinite as exc:
                out.append(str(exc))
        return out
    try:
        return list(summarize(scenarios, engine, max_batch=max_batch))
    except StateNotFinite as exc:
        if len(scenarios) == 1:
            return [str(exc)]
    half = len(scenarios) // 2
    return (_summaries(scenarios[:half], engine, max_batch)
            + _summaries(scenarios[half:], engine, max_batch))


def summarize(scenarios: Sequence[Scenario], engine: str, *, max_batch: int = MAX_BATCH,
              progress: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """For each scenario exactly ``metrics.summarize(simulator.simulate(sc), sc)``, on the
    engine named; ``progress(k)`` is told the runs finished."""
    if engine == "batch":
        return batch.summarize_batch(list(scenarios), max_batch=max_batch, progress=progress)
    from world import metrics, simulator

    out = []
    for sc in scenarios:
        out.append(metrics.summarize(simulator.simulate(sc), sc))
        if progress is not None:
            progress(len(out))
    return out
