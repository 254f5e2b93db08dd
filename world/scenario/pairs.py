"""The pairs of a team: which start close to each other, and the paper's assumptions a
heterogeneous team breaks, pair by pair, with each pair's own sizes (docs/heterogeneous.md):
Assumption 2 against the larger D of an edge's two agents (both repulsions off at the
formation), Assumption 3 against the smaller D of a pair (where the proof starts), each
agent's sensor against its own D, Theorem 2 against each pair's own bound, and the distance
a pair needs to stop under its a_max bounds."""

from __future__ import annotations

import math

import numpy as np

from agent import bounds
from agent.spec import RunSpec
from world.scenario import team


def close_pairs(s: RunSpec, dist: float) -> list[tuple[int, int, float]]:
    """(i, j, |z_i - z_j|) of the agents that start within ``dist`` of each other, in the
    order of ``s.agents``. The candidates come from a grid of cells ``dist`` wide (an agent
    is compared with those of its cell and the eight around it: linear time for a swarm that
    is spread out, where comparing every pair took minutes for 10 000 agents), math.dist
    decides, as it always did."""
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


def warnings(s) -> list[str]:
    """The warnings of a heterogeneous team (a ``Scenario``), one line each."""
    a, eps = team.arrays_of(s)
    ids, index = s.ids, {x: k for k, x in enumerate(s.ids)}
    w = []
    for e in s.edges:
        norm = math.hypot(*e.c)
        far = max(a.D[index[e.src]], a.D[index[e.dst]])
        if norm <= far:
            w.append(f"Assumption 2: |c_{e.src},{e.dst}| = {norm:.3g} is not above D = "
                     f"{far:g} (the larger D of agents {e.src} and {e.dst})")
    for i, j, dist in close_pairs(s, float(a.D.max())):
        near = min(a.D[index[i]], a.D[index[j]])
        if dist <= near:
            w.append(f"Assumption 3: agents {i} and {j} start {dist:.3g} m apart, within "
                     f"D = {near:g} (the smaller D of the two)")
    if s.sensing.mode == "sensor":
        short = [(x, s.sensing.range_of(x), a.D[k]) for k, x in enumerate(ids)
                 if s.sensing.range_of(x) < a.D[k]]
        if short:
            x, r, D = short[0]
            w.append(f"sensing.range: the range sensor of agent {x} reaches {r:g} m, less than "
                     f"its D = {D:g}: its avoidance does not see agents between {r:g} m and D"
                     + (f" ({len(short)} agents reach less than their D)" if len(short) > 1
                        else ""))
    if s.n > 1:
        w += _pair_lines(s, a, eps)
    return w


def _worst(bad: np.ndarray, score: np.ndarray) -> tuple[int, int, int]:
    """How many pairs i < j are ``bad``, and the one of them with the largest ``score``."""
    i, j = np.nonzero(np.triu(bad, k=1))
    q = int(np.argmax(score[i, j]))
    return len(i), int(i[q]), int(j[q])


def _pair_lines(s, a: team.Arrays, eps: np.ndarray) -> list[str]:
    """Theorem 2 per pair and the a_max stopping distance per pair."""
    p, ids, w = s.control, s.ids, []
    dab = s.safety()
    P = s.n * (s.n - 1) // 2
    if p.method == "rvf":
        t2 = team.pair_theorem2(a)
        with np.errstate(over="ignore"):  # two epsilons near the float limit: inf is above
            mean = (eps[:, None] + eps[None, :]) / 2.0
        bad = mean <= t2
        if np.triu(bad, k=1).any():
            count, i, j = _worst(bad, t2 / mean)
            w.append(f"Theorem 2 (per pair): {count} of {P} pairs have (eps_a + eps_b) / 2 not "
                     f"above their own bound; the worst, agents {ids[i]} and {ids[j]}: "
                     f"{mean[i, j]:.4g} against {t2[i, j]:.4g} (d_ab = {dab[i, j]:g}); a pair "
                     "that meets alone is not guaranteed to keep its d_ab")
    if p.a_max_enabled:
        amax = np.array([x.a_max for x in s.laws])
        stop = bounds.stop_distance(a.M1bar[:, None], a.M1bar[None, :], amax[:, None],
                                    amax[None, :])
        room = np.minimum(a.D[:, None], a.D[None, :]) - dab
        bad = stop > room
        if np.triu(bad, k=1).any():
            count, i, j = _worst(bad, stop - room)
            w.append(f"a_max: agents {ids[i]} and {ids[j]} closing head-on at M1bar_a + "
                     f"M1bar_b = {a.M1bar[i] + a.M1bar[j]:g} m/s need {stop[i, j]:.3g} m to "
                     f"stop at a_max_a + a_max_b = {amax[i] + amax[j]:g} m/s^2, more than "
                     f"D_ab - d_ab = {room[i, j]:.3g} m: no epsilon keeps d_ab in such an "
                     f"approach ({count} of {P} pairs)")
    return w
