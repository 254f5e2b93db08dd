"""Double integrators (eqs. 1-2), stepped exactly under a zero-order hold on u.

With u constant over [t, t + dt]:  z += v dt + u dt^2 / 2,  v += u dt.  No integration error.
"""

from __future__ import annotations

import numpy as np


def step(z: np.ndarray, v: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One exact step for every agent; arrays of shape (n, 2). Returns new (z, v)."""
    z_next = z + v * dt + u * (0.5 * dt * dt)
    v_next = v + u * dt
    return z_next, v_next
