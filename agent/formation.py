"""The formation term gamma_i of eq. (10), agent i's block, from its neighbours only.

Row i of (L (x) I2) v is n_i v_i - sum_{j in N_i} v_j, and the position error of eq. (6) is
ztilde_i = n_i z_i - sum_{j in N_i} (z_j + c_ji), so agent i needs nothing but the states of
the agents it listens to and the labels c_ji of those edges.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from agent.params import ControlParams
from agent.saturation import saturate

Vec = tuple[float, float]


@dataclass(frozen=True)
class Neighbour:
    """What agent i knows of one j in N_i: its state and the label c_ji of edge (R_j, R_i)."""

    z: Vec
    v: Vec
    c: Vec  # c_ji: agent i wants z_i = z_j + c_ji


def position_error(z: Vec, neighbours: Sequence[Neighbour]) -> Vec:
    """ztilde_i = n_i z_i - sum_{j in N_i} (z_j + c_ji)   (eqs. 5-6)."""
    n = len(neighbours)
    sx = 0.0
    sy = 0.0
    for nb in neighbours:
        sx += nb.z[0] + nb.c[0]
        sy += nb.z[1] + nb.c[1]
    return (n * z[0] - sx, n * z[1] - sy)


def gamma(z: Vec, v: Vec, neighbours: Sequence[Neighbour], p: ControlParams) -> Vec:
    """gamma_i = -sigma_2( n_i v_i - sum_j v_j + sigma_1( eta ztilde_i + v_i ) )   (eq. 10).

    Each sigma_k saturates component by component at M_k.
    """
    n = len(neighbours)
    ex, ey = position_error(z, neighbours)
    svx = 0.0
    svy = 0.0
    for nb in neighbours:
        svx += nb.v[0]
        svy += nb.v[1]
    kind, frac = p.saturation, p.saturation_linear_fraction
    inner_x = saturate(p.eta * ex + v[0], p.M1, kind, frac)
    inner_y = saturate(p.eta * ey + v[1], p.M1, kind, frac)
    gx = -saturate(n * v[0] - svx + inner_x, p.M2, kind, frac)
    gy = -saturate(n * v[1] - svy + inner_y, p.M2, kind, frac)
    return (gx, gy)
