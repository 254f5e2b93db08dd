"""The epsilon bounds of Theorems 2 and 3 and the RVF bound of Remark 2, for one team and per
pair of a heterogeneous team (docs/heterogeneous.md derives the pair's).

K = 4 M1bar^2 D^2 / (D^2 - d^2) + sqrt(2) D M2, with M1bar = M1 + alpha (Proposition 1).

A pair (a, b) with values of its own keeps d_ab when the mean of its two epsilons is above
``pair_theorem2``: K of the pair's mean M1bar and M2, the smaller D and its own d_ab, over
d_ab^2. With equal values it is Theorem 2's bound, bit for bit (the means of two equal
floats are that float), and ``pair_theorem3`` is Theorem 3's. The pair functions take floats
or numpy arrays (element by element, the same IEEE operations).
"""

from __future__ import annotations

import math

import numpy as np

SQRT2 = math.sqrt(2.0)


def _kbar(D, d, m1bar, M2):
    """K of eqs. (26)-(27) with M1bar given."""
    return 4.0 * m1bar * m1bar * D * D / (D * D - d * d) + SQRT2 * D * M2


def _k(D: float, d: float, M1: float, M2: float, alpha: float) -> float:
    return _kbar(D, d, M1 + alpha, M2)


def theorem2(D: float, d: float, M1: float, M2: float, alpha: float = 0.0) -> float:
    """Theorem 2: eps > K / d^2 keeps two agents apart (28.59 for the paper's numbers)."""
    return _k(D, d, M1, M2, alpha) / (d * d)


def theorem3(D: float, d: float, M1: float, M2: float, rho: int, alpha: float = 0.0) -> float:
    """Theorem 3: eps > 2 K / (d^2 (2 + (rho - 1) sqrt 2)) with rho agents in M_a.

    rho = 1 gives Theorem 2's bound; rho = 9 gives 4.295 for the paper's numbers.
    """
    if rho < 1:
        raise ValueError("rho must be at least 1")
    return 2.0 * _k(D, d, M1, M2, alpha) / (d * d * (2.0 + (rho - 1) * SQRT2))


def rvf_norm_bound(D: float, epsilon: float, rho: int) -> float:
    """Remark 2: ||beta_i|| <= sqrt(2) D eps rho."""
    return math.sqrt(2.0) * D * epsilon * rho


# --- per pair (docs/heterogeneous.md) ---------------------------------------------------------


def pair_k(D_a, D_b, d_ab, M1bar_a, M1bar_b, M2_a, M2_b):
    """K_ab: K of the pair's mean M1bar and mean M2, at D_ab = min(D_a, D_b) (where both
    repulsions are on) and d_ab (eq. H5 of docs/heterogeneous.md)."""
    D = np.minimum(D_a, D_b)
    with np.errstate(over="ignore", invalid="ignore"):  # values near the float limit: inf/nan
        return _kbar(D, d_ab, (M1bar_a + M1bar_b) / 2.0, (M2_a + M2_b) / 2.0)


def pair_theorem2(D_a, D_b, d_ab, M1bar_a, M1bar_b, M2_a, M2_b):
    """Theorem 2 for a pair (a, b): (eps_a + eps_b) / 2 > K_ab / d_ab^2 keeps a and b farther
    than d_ab apart once they are within D_ab of each other (eq. H6)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return pair_k(D_a, D_b, d_ab, M1bar_a, M1bar_b, M2_a, M2_b) / (d_ab * d_ab)


def pair_theorem3(D_a, D_b, d_ab, M1bar_a, M1bar_b, M2_a, M2_b, rho, m_a, eps_a, eps_b):
    """Theorem 3 for a pair (a, b) from a's side, a having rho agents in M_a (b one of them):
    the bound (eps_a + eps_b) / 2 must be above, at the scenario's ratio eps_a : eps_b (eq.
    H9). ``m_a``: the smallest d_a,lambda over a's other agents (the credit of the paper's
    cross terms, its Assumption C); rho = 1 is ``pair_theorem2``."""
    rho = np.asarray(rho)
    if np.any(rho < 1):
        raise ValueError("rho must be at least 1")
    mean = (eps_a + eps_b) / 2.0
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        credit = np.where(rho > 1, (rho - 1) * SQRT2 * (m_a / d_ab) * (eps_a / mean), 0.0)
    k = pair_k(D_a, D_b, d_ab, M1bar_a, M1bar_b, M2_a, M2_b)
    return 2.0 * k / (d_ab * d_ab * (2.0 + credit))


def stop_distance(M1bar_a, M1bar_b, a_max_a, a_max_b):
    """How far a pair closing head-on along an axis at its largest speed (M1bar_a + M1bar_b,
    Proposition 1 by component) travels before the a_max bounds can stop it: (M1bar_a +
    M1bar_b)^2 / (2 (a_max_a + a_max_b)). Whatever the epsilons, a pair needs D_ab - d_ab
    above it (docs/heterogeneous.md, the a_max remark)."""
    with np.errstate(over="ignore"):  # bounds near the float limit: inf, compared as such
        v = M1bar_a + M1bar_b
        return v * v / (2.0 * (a_max_a + a_max_b))
