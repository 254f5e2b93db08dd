"""The paper's assumptions a scenario breaks, checked once it is valid: not errors, warnings
(``Scenario.warnings``), and the run goes on."""

from __future__ import annotations

import math

import numpy as np

from agent import bounds
from agent.spec import RunSpec
from world.scenario.graph import has_spanning_tree, target_shape


def _close_pairs(s: RunSpec, dist: float) -> list[tuple[int, int, float]]:
    """(i, j, |z_i - z_j|) of the agents that start within ``dist`` of each other, in the
    order of ``s.agents``: numpy finds the candidates a row at a time (quick for thousands),
    math.dist decides, as it always did."""
    pos = np.array([a.position for a in s.agents], dtype=float).reshape(-1, 2)
    out = []
    with np.errstate(over="ignore", invalid="ignore"):  # far-off agents: inf is "not close"
        for k in range(len(pos) - 1):
            d = np.hypot(*(pos[k + 1:] - pos[k]).T)
            for m in np.flatnonzero(d <= dist * (1 + 1e-9)):
                a, b = s.agents[k], s.agents[k + 1 + int(m)]
                if (exact := math.dist(a.position, b.position)) <= dist:
                    out.append((a.id, b.id, exact))
    return out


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
