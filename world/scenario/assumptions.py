"""The paper's assumptions a scenario breaks, checked once it is valid: not errors, warnings
(``Scenario.warnings``), and the run goes on."""

from __future__ import annotations

import math

from agent import bounds
from agent.spec import RunSpec
from world.scenario.graph import has_spanning_tree, target_shape


def _close_pairs(s: RunSpec, dist: float) -> list[tuple[int, int, float]]:
    """(i, j, |z_i - z_j|) of the agents that start within ``dist`` of each other, in the
    order of ``s.agents``. The candidates come from a grid of cells ``dist`` wide (an agent
    is compared with those of its cell and the eight around it: linear time for a swarm that
    is spread out), math.dist decides, as it always did."""
    agents = s.agents
    if not dist > 0 or not math.isfinite(dist):
        return []
    cells: dict[tuple[int, int], list[int]] = {}
    for k, a in enumerate(agents):
        x, y = a.position
        cells.setdefault((math.floor(x / dist), math.floor(y / dist)), []).append(k)
    found = []
    for (cx, cy), members in cells.items():
        near = [m for dx in (-1, 0, 1) for dy in (-1, 0, 1)
                for m in cells.get((cx + dx, cy + dy), ())]
        for k in members:
            for m in near:
                if m > k and (exact := math.dist(agents[k].position,
                                                 agents[m].position)) <= dist:
                    found.append((k, m, exact))
    found.sort()
    return [(agents[k].id, agents[m].id, exact) for k, m, exact in found]


def warnings_of(s: RunSpec) -> tuple[str, ...]:
    """The warnings of a valid scenario: each assumption of the paper it breaks, in a line."""
    p = s.control
    w = []
    if s.n > 1 and not has_spanning_tree(s):
        w.append("Assumption 1: the formation graph has no spanning tree; the formation "
                 "cannot converge")
    _, residual = target_shape(s)
    if residual > 1e-9:
        w.append(f"formation vectors: no formation satisfies every c_ji (residual "
                 f"{residual:.3g} m); the agents settle on a compromise")
    for e in s.edges:
        norm = math.hypot(*e.c)
        if norm <= p.D:
            w.append(f"Assumption 2: |c_{e.src},{e.dst}| = {norm:.3g} is not above D = {p.D:g}")
    for i, j, dist in _close_pairs(s, p.D):
        w.append(f"Assumption 3: agents {i} and {j} start {dist:.3g} m apart, "
                 f"within D = {p.D:g}")
    sens = s.sensing
    if sens.mode == "sensor" and sens.range < p.D:
        w.append(f"sensing.range: the range sensor reaches {sens.range:g} m, less than "
                 f"D = {p.D:g}: the avoidance does not see agents between {sens.range:g} m "
                 "and D")
    if p.method == "rvf":
        t2 = bounds.theorem2(p.D, p.d, p.M1, p.M2, p.alpha)
        if p.epsilon <= t2:
            w.append(f"Theorem 2: epsilon = {p.epsilon:g} is not above its bound {t2:.4g} "
                     "(rho = 1); two agents meeting alone are not guaranteed to keep d")
    return tuple(w)
