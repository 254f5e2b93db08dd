"""The per-pair bound table of a scenario (``formation bound CONFIG``): for every pair its d_ab,
D_ab, the bound of Theorem 2 per pair on (eps_a + eps_b) / 2 (docs/heterogeneous.md, eq. H6),
what the scenario sets, the margin, and whether the a_max bounds can stop the pair head-on;
and per agent the smallest epsilon under the rule of "auto" (each agent covers its worst
pair). A homogeneous scenario is one kind of pair: the paper's Theorem 2 bound for all."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent import bounds
from world.scenario import Scenario, team


@dataclass(frozen=True)
class Table:
    """Per pair i < j (index arrays ``i``, ``j`` into ``ids``) and per agent."""

    ids: tuple[int, ...]
    i: np.ndarray
    j: np.ndarray
    d_ab: np.ndarray
    D_ab: np.ndarray
    required: np.ndarray  # K_ab / d_ab^2: (eps_a + eps_b) / 2 must be above it
    mean: np.ndarray  # (eps_a + eps_b) / 2 as the scenario sets it
    stops: np.ndarray | None  # the a_max bounds stop a head-on approach within D_ab - d_ab
    agent_required: np.ndarray  # per agent: the largest required of its pairs
    agent_set: np.ndarray  # per agent: its epsilon

    @property
    def margin(self) -> np.ndarray:
        """The scenario's mean over the required one: above 1 keeps the pair's d_ab."""
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return self.mean / self.required

    def kinds(self) -> list[tuple[np.ndarray, int]]:
        """The pairs grouped by kind (same d_ab, D_ab, required, mean and stopping), worst
        margin first: (indices into the pair arrays, in pair order; how many)."""
        stops = self.stops if self.stops is not None else np.ones_like(self.d_ab, dtype=bool)
        key = np.stack([self.d_ab, self.D_ab, self.required, self.mean, stops], axis=1)
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        groups = [np.flatnonzero(inverse.reshape(-1) == g) for g in range(len(first))]
        groups.sort(key=lambda g: (self.margin[g[0]], g[0]))
        return [(g, len(g)) for g in groups]


def table(sc: Scenario) -> Table:
    """The bound table of a loaded scenario (every pair: O(n^2) memory)."""
    a, eps = team.arrays_of(sc)
    n = sc.n
    i, j = np.triu_indices(n, k=1)
    r = a.radius
    d_ab = r[i] + r[j]
    D_ab = np.minimum(a.D[i], a.D[j])
    required = bounds.pair_theorem2(a.D[i], a.D[j], d_ab, a.M1bar[i], a.M1bar[j], a.M2[i],
                                    a.M2[j])
    with np.errstate(over="ignore"):
        mean = (eps[i] + eps[j]) / 2.0
    stops = None
    if sc.control.a_max_enabled:
        amax = np.array([p.a_max for p in sc.laws])
        stops = bounds.stop_distance(a.M1bar[i], a.M1bar[j], amax[i], amax[j]) <= D_ab - d_ab
    agent_required = np.full(n, -np.inf)
    if len(i):
        np.maximum.at(agent_required, i, required)
        np.maximum.at(agent_required, j, required)
    return Table(sc.ids, i, j, d_ab, D_ab, required, mean, stops, agent_required, eps)


def pair_names(t: Table, rows: np.ndarray, limit: int = 4) -> str:
    """``1-2, 1-4, 2-5 and 18 more``."""
    shown = [f"{t.ids[t.i[k]]}-{t.ids[t.j[k]]}" for k in rows[:limit]]
    more = len(rows) - limit
    return ", ".join(shown) + (f" and {more} more" if more > 0 else "")


def to_json(t: Table) -> dict:
    """Every pair and every agent, for ``--json``."""
    pairs = []
    for k in range(len(t.i)):
        row = {"a": t.ids[t.i[k]], "b": t.ids[t.j[k]], "d_ab": float(t.d_ab[k]),
               "D_ab": float(t.D_ab[k]), "required": float(t.required[k]),
               "set": float(t.mean[k]), "margin": float(t.margin[k]),
               "kept": bool(t.mean[k] > t.required[k])}
        if t.stops is not None:
            row["a_max_stops"] = bool(t.stops[k])
        pairs.append(row)
    agents = [{"id": x, "required": float(t.agent_required[k]), "set": float(t.agent_set[k])}
              for k, x in enumerate(t.ids)]
    return {"pairs": pairs, "agents": agents}
