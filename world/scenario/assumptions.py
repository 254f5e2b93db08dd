"""The paper's assumptions a scenario breaks, checked once it is valid: not errors, warnings
(``Scenario.warnings``), and the run goes on."""

from __future__ import annotations

import math

from agent import bounds
from agent.spec import RunSpec
from world.scenario import pairs
from world.scenario.graph import has_spanning_tree, target_shape


def warnings_of(s) -> tuple[str, ...]:
    """The warnings of a valid scenario (a ``Scenario``): each assumption of the paper it
    breaks, in a line; for a heterogeneous team, with each pair's own sizes
    (docs/heterogeneous.md)."""
    p = s.control
    w = []
    if s.n > 1 and not has_spanning_tree(s):
        w.append("Assumption 1: the formation graph has no spanning tree; the formation "
                 "cannot converge")
    _, residual = target_shape(s)
    if residual > 1e-9:
        w.append(f"formation vectors: no formation satisfies every c_ji (residual "
                 f"{residual:.3g} m); the agents settle on a compromise")
    if s.heterogeneous:
        w += pairs.warnings(s)
    else:
        w += _one_size(s)
    if p.a_max_enabled and not p.a_max > 2 * p.M1:
        w.append(f"controller.a_max: a_max = {p.a_max:g} is not above 2 M1 = {2 * p.M1:g}: "
                 "the norm bound cuts the formation term of eq. (10) below the 2 M1 its "
                 "saturations need")
    return tuple(w)


def _one_size(s: RunSpec) -> list[str]:
    """Assumptions 2 and 3, the sensor's range and Theorem 2 for a team of one kind."""
    p = s.control
    w = []
    for e in s.edges:
        norm = math.hypot(*e.c)
        if norm <= p.D:
            w.append(f"Assumption 2: |c_{e.src},{e.dst}| = {norm:.3g} is not above D = {p.D:g}")
    for i, j, dist in pairs.close_pairs(s, p.D):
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
    stop = bounds.stop_distance(p.M1bar, p.M1bar, p.a_max, p.a_max)
    if p.a_max_enabled and s.n > 1 and stop > p.D - p.d:
        w.append(f"a_max: two agents closing head-on at 2 M1bar = {2 * p.M1bar:g} m/s need "
                 f"{stop:.3g} m to stop at 2 a_max, more than D - d = {p.D - p.d:g} m: no "
                 "epsilon keeps d in such an approach")
    return w
