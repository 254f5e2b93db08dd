"""The epsilon bounds of Theorems 2 and 3 and the RVF bound of Remark 2.

K = 4 M1bar^2 D^2 / (D^2 - d^2) + sqrt(2) D M2, with M1bar = M1 + alpha (Proposition 1).
"""

from __future__ import annotations

import math


def _k(D: float, d: float, M1: float, M2: float, alpha: float) -> float:
    m1bar = M1 + alpha
    return 4.0 * m1bar * m1bar * D * D / (D * D - d * d) + math.sqrt(2.0) * D * M2


def theorem2(D: float, d: float, M1: float, M2: float, alpha: float = 0.0) -> float:
    """Theorem 2: eps > K / d^2 keeps two agents apart (28.59 for the paper's numbers)."""
    return _k(D, d, M1, M2, alpha) / (d * d)


def theorem3(D: float, d: float, M1: float, M2: float, rho: int, alpha: float = 0.0) -> float:
    """Theorem 3: eps > 2 K / (d^2 (2 + (rho - 1) sqrt 2)) with rho agents in M_a.

    rho = 1 gives Theorem 2's bound; rho = 9 gives 4.295 for the paper's numbers.
    """
    if rho < 1:
        raise ValueError("rho must be at least 1")
    return 2.0 * _k(D, d, M1, M2, alpha) / (d * d * (2.0 + (rho - 1) * math.sqrt(2.0)))


def rvf_norm_bound(D: float, epsilon: float, rho: int) -> float:
    """Remark 2: ||beta_i|| <= sqrt(2) D eps rho."""
    return math.sqrt(2.0) * D * epsilon * rho
