"""Linear saturations (Definition 3 of the paper).

A linear saturation for (L, M), L <= M, is continuous, non-decreasing, x*sigma(x) > 0 for
x != 0, sigma(x) = x for |x| <= L and |sigma(x)| <= M everywhere.

Two are offered:
- hard clipping, L = M: what the condition 2 M1 < M2 of eq. (10) is written for, and the
  default;
- a smooth one, linear up to L < M and then bending smoothly (C1) towards M.
M * tanh(x / M) is deliberately not offered: it is not linear anywhere, so it is not a linear
saturation in the sense of Definition 3.
"""

from __future__ import annotations

import math

HARD = "hard"
SMOOTH = "smooth"
KINDS = (HARD, SMOOTH)


def hard(x: float, m: float) -> float:
    """Hard clip of x to [-m, m] (Definition 3 with L = M)."""
    if x > m:
        return m
    if x < -m:
        return -m
    return x


def smooth(x: float, lin: float, m: float) -> float:
    """Linear on [-lin, lin], then lin + (m - lin) tanh((|x| - lin) / (m - lin)) with x's sign.

    Slope 1 at |x| = lin on both sides (C1), strictly increasing, bounded by m.
    Requires 0 < lin < m.
    """
    ax = abs(x)
    if ax <= lin:
        return x
    w = m - lin
    # lin + w can round one ulp above m where tanh reaches 1.0: Definition 3 wants |y| <= m.
    y = min(lin + w * math.tanh((ax - lin) / w), m)
    return y if x > 0 else -y


def saturate(x: float, m: float, kind: str = HARD, linear_fraction: float = 1.0) -> float:
    """sigma_k(x) with bound M_k = m; for ``smooth`` L = linear_fraction * m."""
    if kind == HARD or linear_fraction >= 1.0:
        return hard(x, m)
    return smooth(x, linear_fraction * m, m)
