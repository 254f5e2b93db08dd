"""Collision avoidance terms beta_i: the paper's RVF (eqs. 12-13) and the RPA comparison.

Both act only on the agents within the sensing distance D (the set M_i of Section 3.2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec = tuple[float, float]


def delta(dist: float, D: float) -> bool:
    """delta_ij of eq. (13): on when d_ij <= D, off otherwise."""
    return dist <= D


def rvf(z: Vec, others: Sequence[Vec], D: float, epsilon: float) -> tuple[Vec, tuple[bool, ...]]:
    """beta_i = -eps * sum_{j in M_i} delta_ij [p_ij - q_ij, p_ij + q_ij]   (eqs. 12-14).

    p_ij = x_j - x_i, q_ij = y_j - y_i. The field is a counter-clockwise unstable focus
    around z_j, not a gradient; the sign and rotation sense are the paper's.
    Returns beta_i and, for each entry of ``others``, whether delta_ij was on.
    """
    bx = 0.0
    by = 0.0
    active = []
    for zj in others:
        p = zj[0] - z[0]
        q = zj[1] - z[1]
        on = delta(math.hypot(p, q), D)
        active.append(on)
        if on:
            bx += p - q
            by += p + q
    return (-epsilon * bx, -epsilon * by), tuple(active)


def rpa(z: Vec, others: Sequence[Vec], D: float, gain: float) -> tuple[Vec, tuple[bool, ...]]:
    """Repulsive potential comparison: Khatib's FIRAS term with sensing radius D.

    beta_i = k * sum_{d_ij <= D} (1/d_ij - 1/D) (1/d_ij^2) (z_i - z_j) / d_ij.

    The paper compares against Tatsch's potential without writing it out; this stand-in with
    k = 1 reproduces the paper's behaviour (see shared/BRIEF.md). Coincident agents (d_ij = 0)
    have no direction to push along and contribute nothing.
    """
    bx = 0.0
    by = 0.0
    active = []
    for zj in others:
        dx = z[0] - zj[0]
        dy = z[1] - zj[1]
        dist = math.hypot(dx, dy)
        on = delta(dist, D)
        active.append(on)
        if on and dist > 0.0:
            s = gain * (1.0 / dist - 1.0 / D) / (dist * dist) / dist
            bx += s * dx
            by += s * dy
    return (bx, by), tuple(active)
