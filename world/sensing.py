"""The world's range sensor: for every agent, the agents within range of it at a step.

The search is a uniform grid with cells of the sensor's range, in numpy: each agent is
compared only with the agents of its own and the eight surrounding cells, so a step costs
O(n log n) (the sort) plus the pairs that are near, instead of O(n^2). Below ``DENSE``
agents every pair is compared at once, which is faster there; both give the same pairs.

The accept test is the agent's own (``agent.sensing.within``, i.e. the controller's d_ij):
d = sqrt(p p + q q), which numpy computes bit for bit as Python does (every operation is
IEEE-rounded), so the sensor never disagrees with the controller at the edge.
"""

from __future__ import annotations

import numpy as np

from agent import sensing
from agent.spec import RunSpec

Reading = tuple[tuple[int, tuple[float, float]], ...]  # (id, measured position), by id
DENSE = 32  # up to this many agents, all pairs are compared (faster than the grid, measured)
_OFFSETS = [(dx, dy) for dx in (-1.0, 0.0, 1.0) for dy in (-1.0, 0.0, 1.0)]


def near_pairs(z: np.ndarray, rng: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j), i != j, with z_j within ``rng`` of z_i (``rng[i]`` when it is an
    array, one range per agent), sorted by i then j. Agents whose position is not finite are
    in no pair."""
    ok = np.flatnonzero(np.isfinite(z).all(axis=1))
    if ok.size < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    if ok.size <= DENSE:  # few agents: every pair at once is cheaper than the grid's sorting
        i, j = np.meshgrid(ok, ok, indexing="ij")
        return _accept(z, i.ravel(), j.ravel(), rng)
    cell = float(np.max(rng))  # the grid's cells hold the longest range
    with np.errstate(over="ignore", invalid="ignore"):
        cells = np.floor(z[ok] / cell)
        lo = cells.min(axis=0) - 1.0
        width = cells.max(axis=0) - lo + 2.0
    # one exact float key per cell, while the cells fit in 2^52 (a run that has flown apart
    # does not: then everyone is compared with everyone)
    if not (np.isfinite(width).all() and width[0] < 2.0**52 / width[1]):
        i, j = np.meshgrid(ok, ok, indexing="ij")
        return _accept(z, i.ravel(), j.ravel(), rng)
    span = width[1]
    keys = (cells[:, 0] - lo[0]) * span + (cells[:, 1] - lo[1])
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    firsts, counts = [], []
    for ox, oy in _OFFSETS:
        target = (cells[:, 0] + ox - lo[0]) * span + (cells[:, 1] + oy - lo[1])
        start = np.searchsorted(sorted_keys, target, side="left")
        end = np.searchsorted(sorted_keys, target, side="right")
        firsts.append(start)
        counts.append(end - start)
    first, count = np.concatenate(firsts), np.concatenate(counts)
    owner = np.tile(np.arange(ok.size), len(_OFFSETS))
    i = np.repeat(owner, count)
    step_in = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    j = order[np.repeat(first, count) + step_in]
    return _accept(z, ok[i], ok[j], rng)


def _accept(z: np.ndarray, i: np.ndarray, j: np.ndarray, rng: float | np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    keep = i != j
    i, j = i[keep], j[keep]
    reach = rng[i] if isinstance(rng, np.ndarray) else rng  # agent i's own sensor
    with np.errstate(over="ignore", invalid="ignore"):  # inf - inf: such pairs fail below
        p = z[j, 0] - z[i, 0]
        q = z[j, 1] - z[i, 1]
        inside = np.sqrt(p * p + q * q) <= reach  # agent.sensing.within, element by element
    i, j = i[inside], j[inside]
    order = np.lexsort((j, i))
    return i[order], j[order]


class RangeSensor:
    """What the world's sensor reports to every agent at a step (sensor mode)."""

    def __init__(self, spec: RunSpec) -> None:
        self.ids = spec.ids
        self.sensing = spec.sensing
        self.seed = spec.latency.seed
        self.on = spec.sensing.mode == sensing.SENSOR
        # one range for all, or each agent's own (a heterogeneous team)
        self.range: float | np.ndarray = spec.sensing.range
        if spec.sensing.ranges:
            self.range = np.array([spec.sensing.range_of(a) for a in self.ids], dtype=float)

    def read(self, k: int, z: np.ndarray, zl: list) -> list[Reading]:
        """Per agent (in the order of ``ids``): the agents within range at step k, with the
        positions the sensor measures (``zl`` is ``z.tolist()``: the floats an agent would
        receive for them). Empty readings in beacons mode."""
        n = len(self.ids)
        if not self.on:
            return [()] * n
        out: list[list] = [[] for _ in range(n)]
        amp, seed, ids = self.sensing.noise, self.seed, self.ids
        for a, b in zip(*near_pairs(z, self.range), strict=True):
            a, b = int(a), int(b)
            out[a].append((ids[b], sensing.measured(tuple(zl[b]), seed, ids[a], ids[b], k,
                                                    amp)))
        return [tuple(r) for r in out]
