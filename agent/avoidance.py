"""Collision avoidance terms beta_i: the paper's RVF (eqs. 12-13) and the RPA comparison.

Both act only on the agents within the sensing distance D (the set M_i of Section 3.2).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

Vec = tuple[float, float]


def delta(dist: float, D: float) -> bool:
    """delta_ij of eq. (13): on when d_ij <= D, off otherwise."""
    return dist <= D


def smooth_delta(dist: float, D: float, band: float) -> float:
    """A continuous delta_ij (the paper's future work): 1 up to D - band, 0 from D on, and
    smoothstep s^2 (3 - 2 s), s = (D - d_ij) / band, in between (C1, monotone, in [0, 1])."""
    if dist >= D:
        return 0.0
    if dist <= D - band:
        return 1.0
    s = (D - dist) / band
    return s * s * (3.0 - 2.0 * s)


def _offsets(z: Vec, others: Sequence[Vec]) -> Iterator[tuple[float, float, float]]:
    """(p_ij, q_ij, d_ij) for each z_j of ``others``: p = x_j - x_i, q = y_j - y_i (eq. 14)."""
    for zj in others:
        p = zj[0] - z[0]
        q = zj[1] - z[1]
        # sqrt(p p + q q), not math.hypot: numpy computes this formula the same way, bit for
        # bit, so the batched engine (world/batch*.py) gives the same d_ij (hypot differs in
        # the last bit between math and numpy).
        yield p, q, math.sqrt(p * p + q * q)


def rvf(z: Vec, others: Sequence[Vec], D: float, epsilon: float,
        band: float = 0.0) -> tuple[Vec, tuple[bool, ...]]:
    """beta_i = -eps * sum_{j in M_i} delta_ij [p_ij - q_ij, p_ij + q_ij]   (eqs. 12-14).

    p_ij = x_j - x_i, q_ij = y_j - y_i. The field is a counter-clockwise unstable focus
    around z_j, not a gradient; the sign and rotation sense are the paper's.
    band = 0 is eq. (13)'s switch; band > 0 the smooth switch of ``smooth_delta``.
    Returns beta_i and, for each entry of ``others``, whether delta_ij was non-zero.
    """
    bx = 0.0
    by = 0.0
    active = []
    for p, q, dist in _offsets(z, others):
        if band > 0.0:
            w = smooth_delta(dist, D, band)
            on = w > 0.0
        else:
            on = delta(dist, D)
            w = 1.0
        active.append(on)
        if on:
            bx += w * (p - q)
            by += w * (p + q)
    return (-epsilon * bx, -epsilon * by), tuple(active)


def rpa(z: Vec, others: Sequence[Vec], D: float, gain: float) -> tuple[Vec, tuple[bool, ...]]:
    """Repulsive potential comparison: Khatib's FIRAS term with sensing radius D.

    beta_i = k * sum_{d_ij <= D} (1/d_ij - 1/D) (1/d_ij^2) (z_i - z_j) / d_ij.

    The paper compares against Tatsch's potential without writing it out; this stand-in with
    k = 1 reproduces the paper's behaviour (see shared/BRIEF.md). Coincident agents (d_ij = 0)
    have no direction to push along and contribute nothing. z_i - z_j is (-p_ij, -q_ij),
    exactly: a float difference changes only its sign when its operands are swapped.
    """
    bx = 0.0
    by = 0.0
    active = []
    for p, q, dist in _offsets(z, others):
        on = delta(dist, D)
        active.append(on)
        if on and dist > 0.0:
            s = gain * (1.0 / dist - 1.0 / D) / (dist * dist) / dist
            bx += s * -p
            by += s * -q
    return (bx, by), tuple(active)
