"""The formation graph's algebra: its Laplacian (Definition 2), the offsets c of eq. (7), the
shape every label c_ji asks for, and Assumption 1 (a spanning tree)."""

from __future__ import annotations

import numpy as np

from agent.spec import RunSpec


def laplacian(scenario: RunSpec) -> np.ndarray:
    """L = Delta - A_d (Definition 2), rows and columns in the order of ``scenario.ids``."""
    index = {a: k for k, a in enumerate(scenario.ids)}
    lap = np.zeros((scenario.n, scenario.n))
    for e in scenario.edges:
        i, j = index[e.dst], index[e.src]
        lap[i, j] -= 1.0
        lap[i, i] += 1.0
    return lap


def formation_offsets(scenario: RunSpec) -> np.ndarray:
    """The vector c of eq. (7), shape (n, 2): row i is sum_{j in N_i} c_ji."""
    index = {a: k for k, a in enumerate(scenario.ids)}
    c = np.zeros((scenario.n, 2))
    for e in scenario.edges:
        c[index[e.dst]] += e.c
    return c


LSTSQ_MAX = 400  # agents; above, lstsq's SVD takes seconds to minutes (54 s for 2000)


def target_shape(scenario: RunSpec) -> tuple[np.ndarray, float]:
    """A formation that satisfies every c_ji (least squares), centred on its mean, and the
    residual max |L z - c|: above zero when no formation satisfies the labels."""
    if scenario.n > LSTSQ_MAX and (fit := _along_a_tree(scenario)) is not None:
        return fit
    lap, c = laplacian(scenario), formation_offsets(scenario)
    if scenario.n > LSTSQ_MAX and has_spanning_tree(scenario):
        z = _centred_least_squares(lap, c)
    else:
        z, *_ = np.linalg.lstsq(lap, c, rcond=None)
    residual = float(np.max(np.abs(lap @ z - c))) if scenario.n else 0.0
    return z - z.mean(axis=0), residual


def _along_a_tree(scenario: RunSpec) -> tuple[np.ndarray, float] | None:
    """``target_shape`` in O(n + |E|) when the labels agree: z_i = z_j + c_ji along a
    spanning tree (a search from an agent that reaches every other), centred. When every
    label is then met (L z = c, to rounding), that z is the exact solution and so the
    least-squares one (the null space of L is span(1)); None when there is no spanning tree
    or some label is not met (the labels disagree: the dense least squares decides). A
    generated swarm of 10 000 agents loads in linear time instead of minutes."""
    root = _root(scenario)
    if root is None:
        return None
    index = {a: k for k, a in enumerate(scenario.ids)}
    out: dict[int, list] = {a: [] for a in scenario.ids}
    for e in scenario.edges:
        out[e.src].append(e)
    z = np.zeros((scenario.n, 2))
    seen, stack = {root}, [root]
    while stack:
        j = stack.pop()
        for e in out[j]:
            if e.dst not in seen:
                seen.add(e.dst)
                z[index[e.dst]] = z[index[j]] + e.c
                stack.append(e.dst)
    src = np.array([index[e.src] for e in scenario.edges], dtype=np.intp)
    dst = np.array([index[e.dst] for e in scenario.edges], dtype=np.intp)
    c = np.array([e.c for e in scenario.edges], dtype=float).reshape(-1, 2)
    r = np.zeros((scenario.n, 2))  # L z - c, edge by edge: (z_i - z_j - c_ji) summed at i
    np.add.at(r, dst, z[dst] - z[src] - c)
    residual = float(np.max(np.abs(r))) if scenario.n else 0.0
    scale = max(1.0, float(np.max(np.abs(c))) if len(c) else 1.0)
    if residual > 1e-12 * scale * max(1, scenario.n):
        return None
    return z - z.mean(axis=0), residual


def _centred_least_squares(lap: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The least-squares z of L z = c with sum(z) = 0, by the normal equations (an LU
    factorisation: 3.5 s for 2000 agents where lstsq took 54 s) and two rounds of iterative
    refinement. When the graph has a spanning tree L's null space is span(1), so
    L^T L + 1 1^T is positive definite and its solution is the centred least-squares one."""
    a = lap.T @ lap + 1.0
    z = np.linalg.solve(a, lap.T @ c)
    for _ in range(2):
        z += np.linalg.solve(a, lap.T @ (c - lap @ z))
    return z


def has_spanning_tree(scenario: RunSpec) -> bool:
    """Assumption 1: some agent reaches every other one along the edges j -> i."""
    return _root(scenario) is not None


def _root(scenario: RunSpec) -> int | None:
    """An agent that reaches every other one along the edges j -> i, or None. Only the
    agent a depth-first search finishes last can (every other one is reached from it or
    reaches nothing it does not), so one search and one check: O(n + |E|)."""
    out: dict[int, list[int]] = {a: [] for a in scenario.ids}
    for e in scenario.edges:
        out[e.src].append(e.dst)
    seen: set[int] = set()
    last = None
    for root in scenario.ids:
        if root in seen:
            continue
        seen.add(root)
        stack = [(root, iter(out[root]))]
        while stack:  # iterative DFS: a root is finished when its stack empties
            node, rest = stack[-1]
            nxt = next((x for x in rest if x not in seen), None)
            if nxt is None:
                stack.pop()
            else:
                seen.add(nxt)
                stack.append((nxt, iter(out[nxt])))
        last = root
    if last is None:
        return None
    reached, stack = {last}, [last]
    while stack:
        for nxt in out[stack.pop()]:
            if nxt not in reached:
                reached.add(nxt)
                stack.append(nxt)
    return last if len(reached) == scenario.n else None
