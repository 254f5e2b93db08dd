"""The vocabulary every part of a sweep shares: the grid (``--vary`` values, points), a row
of results.csv (its columns and cells), a chunk (the runs one worker does in one call) and
``SweepError``.

It sits below the sweep's other files (plan, run, engine, cluster), which import it and each
other in one direction only: run -> plan, cluster, engine; cluster -> engine; all -> grid.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from agent.errors import FormationError
from world.audit import columns as audit_columns
from world.scenario import Scenario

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
    n = math.floor((stop - start) / step + 1e-9) + 1
    if n > MAX_VALUES:  # counted before a value is built: 1:1e12:1e-3 would be 10^15 of them
        raise SweepError(f"--vary {text}: {n:.3g} values; a --vary has at most {MAX_VALUES} "
                         "(a larger STEP, or a smaller range)")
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


MAX_VALUES = 10_000  # of one --vary
MAX_POINTS = 1_000_000  # of a whole grid (each one a run)


def grid_size(varies: Sequence[Vary], methods: Sequence[str], seeds: int) -> int:
    return math.prod(len(v.values) for v in varies) * len(methods) * seeds


def grid(varies: Sequence[Vary], methods: Sequence[str], seeds: int) -> list[Point]:
    n = grid_size(varies, methods, seeds)
    if n > MAX_POINTS:  # counted before a point is built
        raise SweepError(f"the sweep's grid has {n:.3g} points (runs); at most {MAX_POINTS}: "
                         "fewer --vary values, methods or --seeds")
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


@dataclass(frozen=True)
class Chunk:
    """Runs one worker does in one call: ``keys[i]`` (the CSV's identifying cells) is run
    as ``scenarios[i]``."""

    index: int
    engine: str  # "batch" or "reference"
    keys: tuple[tuple[str, ...], ...]
    scenarios: tuple[Scenario, ...]


# What a sweep is handed as each chunk comes back, from local workers or from a cluster: the
# chunk and, for each of its runs, its row or the line saying why it failed, or the exception
# that failed the whole chunk.
ChunkDone = Callable[[Chunk, Any], None]
