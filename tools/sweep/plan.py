"""A sweep before it runs: the points of the grid left after the rows already in
results.csv, each loaded as its Scenario, and the engine that will run them."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tools.sweep.engine import why_not_batch
from tools.sweep.grid import METRICS, Point, SweepError, Vary, grid, header

RESULTS = "results.csv"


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
