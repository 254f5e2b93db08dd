"""The control law of agent/ (formation.py, avoidance.py, control.py, saturation.py) and the
range sensor (world/sensing.py) for every agent of B runs at once, as numpy arrays.

Each function does the reference's float operations in the reference's order, so each
element is the reference's result bit for bit:
- every +, -, *, /, sqrt and comparison is IEEE-rounded the same in numpy and in Python;
- the sums over neighbours and over the agents avoided run in the agent's order (sorted by
  id), as ``np.cumsum`` along that axis, which adds one term after the other; absent terms
  add +0.0, which changes no sum that starts at +0.0 (the reference's starts there, and such
  a sum is never -0.0); cumsum starts at the first term rather than at +0.0, which differs
  only in the sign of a zero, removed by adding +0.0;
- norms are sqrt(x x + y y), the formula the reference uses (never hypot);
- the smooth saturation's tanh is Python's ``math.tanh``, element by element: numpy's
  vectorised tanh (SIMD) is not guaranteed to round as the C library's does.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from world.batch.plan import Graph, Law


def seq_sum(terms: np.ndarray, axis: int) -> np.ndarray:
    """0.0 + t_0 + t_1 + ... along ``axis``, added in order (see the module's docstring)."""
    out = np.zeros(terms.shape[:axis] + terms.shape[axis + 1:])
    for d in range(terms.shape[axis]):
        out = out + np.take(terms, d, axis=axis)
    return out


def saturate(x: np.ndarray, m: np.ndarray, lin: np.ndarray, smooth: np.ndarray) -> np.ndarray:
    """``agent.saturation.saturate`` of (B, ...) values; per run the bound m, the smooth
    saturation's linear part lin and whether it is smooth (else the hard clip). ``x`` is
    overwritten when every run clips hard."""
    # agent.saturation.hard: m above m, -m below -m, else x (NaN stays NaN) = clip to [-m, m]
    if not smooth.any():
        np.maximum(x, -m, out=x)
        return np.minimum(x, m, out=x)
    out = np.minimum(np.maximum(x, -m), m)
    mm, ll = np.broadcast_to(m, x.shape), np.broadcast_to(lin, x.shape)
    sel = np.broadcast_to(smooth.reshape((-1,) + (1,) * (x.ndim - 1)), x.shape)
    ax = np.abs(x)
    bend = sel & (ax > ll)
    out = np.where(sel, x, out)  # |x| <= L: x itself
    if bend.any():
        xs, ms, ls = x[bend], mm[bend], ll[bend]
        w = ms - ls
        arg = (np.abs(xs) - ls) / w
        th = np.array([math.tanh(a) for a in arg.tolist()])
        y = np.minimum(ls + w * th, ms)
        out[bend] = np.where(xs > 0, y, -y)
    return out


def gamma(z: np.ndarray, v: np.ndarray, heard_z: np.ndarray, heard_v: np.ndarray, g: Graph,
          law: Law) -> np.ndarray:
    """gamma_i of eq. (10) for (B, N, 2) own states, from the (B, L, 2) states heard on the
    peer links; the neighbours are summed in the agent's order, padding adding 0.0 + 0.0."""
    # in place where the operands commute (IEEE + and * do) or keep their order
    sx = np.zeros_like(z)
    sv = np.zeros_like(z)
    for d in range(g.nb.shape[1]):
        nz, nv = np.take(heard_z, g.nb[:, d], axis=1), np.take(heard_v, g.nb[:, d], axis=1)
        if g.pad[d] is not None:
            np.copyto(nz, 0.0, where=g.pad[d])
            np.copyto(nv, 0.0, where=g.pad[d])
        nz += g.cd[d]  # z_j + c_ji
        sx += nz
        sv += nv
    e = g.n_in * z
    e -= sx  # n_i z_i - sum (z_j + c_ji)
    e *= law.eta
    e += v  # eta e + v_i
    inner = saturate(e, law.M1, law.lin1, law.smooth_sat)
    outer = g.n_in * v
    outer -= sv
    outer += inner  # n_i v_i - sum v_j + sigma_1(...)
    return np.negative(saturate(outer, law.M2, law.lin2, law.smooth_sat))


def pair_sum(row: np.ndarray, terms: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(B, N): 0.0 + the terms of each row b N + i, added in the order given (``np.bincount``
    adds its weights one after the other into a zeroed array)."""
    return np.bincount(row, weights=terms, minlength=shape[0] * shape[1]).reshape(shape)


Positions = Callable[[np.ndarray, np.ndarray], np.ndarray]


def dense(others: np.ndarray) -> Positions:
    """What agent i knows of j's position, [b, i, j] of a (B, N, N, 2) array."""
    flat = others.reshape(-1, 2)
    return lambda f, bj: np.take(flat, f, axis=0)


def shared(z: np.ndarray) -> Positions:
    """Every agent knows j's position as z[b, j] ((B, N, 2): exact readings, no delay)."""
    flat = z.reshape(-1, 2)
    return lambda f, bj: np.take(flat, bj, axis=0)


@dataclass
class Active:
    """delta_ij of every agent at one step: the flat indices (b, i, j) of (B, N, N) that are
    on, sorted, and rho (B, N), how many each agent had on."""

    flat: np.ndarray
    rho: np.ndarray

    def dense(self) -> np.ndarray:
        B, N = self.rho.shape
        out = np.zeros(B * N * N, dtype=bool)
        out[self.flat] = True
        return out.reshape(B, N, N)


def repulsion(z: np.ndarray, others: Positions, candidates: np.ndarray, law: Law
              ) -> tuple[np.ndarray, Active]:
    """beta_i (B, N, 2) and delta_ij of every run's method (``agent.control.repulsion``: the
    RVF of eqs. (12)-(14), the RPA comparison, or none).

    z: agent i's own position; others: what i knows of j's position; candidates[b, i, j]:
    i avoids j at all (sensor mode: j was sensed; beacons mode: any peer). Only the candidate
    pairs are computed, as a flat list in (b, i, j) order, which is the reference's order
    over j (sorted ids).
    """
    B, N = z.shape[0], z.shape[1]
    if not (law.rvf | law.rpa).all():
        candidates = candidates & (law.rvf | law.rpa)[:, None, None]
    f = np.flatnonzero(candidates)
    row, j = np.divmod(f, N)  # row = b N + i
    b = row // N
    zi = np.take(z.reshape(-1, 2), row, axis=0)
    zj = others(f, b * N + j)
    p = zj[:, 0] - zi[:, 0]
    q = zj[:, 1] - zi[:, 1]
    dist = np.sqrt(p * p + q * q)
    D = law.D.reshape(-1)[row]  # agent i's own D
    on = dist <= D
    band = law.band.reshape(-1)[b]
    smooth = law.rvf[b] & (band > 0.0)
    w = np.ones_like(dist)
    if smooth.any():  # agent.avoidance.smooth_delta
        s = (D - dist) / np.where(smooth, band, 1.0)
        ws = np.where(dist >= D, 0.0, np.where(dist <= law.D_minus_band.reshape(-1)[row], 1.0,
                                               s * s * (3.0 - 2.0 * s)))
        w = np.where(smooth, ws, w)
        on = np.where(smooth, ws > 0.0, on)
    f, row, b, p, q, dist, D, w = (a[on] for a in (f, row, b, p, q, dist, D, w))
    rvf = law.rvf[b]
    tx, ty = w * (p - q), w * (p + q)
    if not rvf.all():  # the RPA's pairs; coincident agents push nothing
        push = ~rvf & (dist > 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = law.rpa_gain.reshape(-1)[b] * (1.0 / dist - 1.0 / D) / (dist * dist) / dist
        tx = np.where(rvf, tx, np.where(push, s * -p, 0.0))
        ty = np.where(rvf, ty, np.where(push, s * -q, 0.0))
    bx, by = pair_sum(row, tx, (B, N)), pair_sum(row, ty, (B, N))
    eps = law.epsilon[..., 0]  # (B, N): each agent's own
    rows = law.rvf[:, None]
    beta = np.stack((np.where(rows, -eps * bx, bx), np.where(rows, -eps * by, by)), axis=-1)
    return beta, Active(f, np.bincount(row, minlength=B * N).reshape(B, N))


def bound_norm(u: np.ndarray, law: Law) -> tuple[np.ndarray, np.ndarray]:
    """Section 4's a_max bound (``agent.control.bound_norm``): (B, N, 2) u and whether it
    scaled each command."""
    ux, uy = u[..., 0], u[..., 1]
    norm = np.sqrt(ux * ux + uy * uy)
    over = law.a_max_on & (norm > law.a_max)
    if not over.any():
        return u, over
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(over, law.a_max / norm, 1.0)
    out = u.copy()
    out[over] = u[over] * s[over][:, None]
    # as the reference: shrink s an ulp at a time while rounding leaves the norm above a_max
    a_max = np.broadcast_to(law.a_max, norm.shape)
    while True:
        ox, oy = out[..., 0], out[..., 1]
        bad = over & (np.sqrt(ox * ox + oy * oy) > a_max)
        if not bad.any():
            return out, over
        s[bad] = np.nextafter(s[bad], 0.0)
        out[bad] = u[bad] * s[bad][:, None]


def pair_distances(z: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """(B, P) d_ij of the pairs (i, j), as ``world.metrics.pairwise_distances`` computes
    them; (z_i - z_j)^2 is (z_j - z_i)^2 bit for bit, so d_ij is d_ji, the controller's and
    the sensor's (``agent.sensing.within``) too."""
    d = np.take(z, i, axis=1) - np.take(z, j, axis=1)
    with np.errstate(over="ignore", invalid="ignore"):
        d *= d
        return np.sqrt(d[..., 0] + d[..., 1])


def sensed(dpair: np.ndarray, rng: np.ndarray, square: np.ndarray, uniform: bool = True
           ) -> np.ndarray:
    """(B, N, N): z_j within range of z_i (``agent.sensing.within``), i != j, from the (B, P)
    pair distances; ``square[i, j]`` is the pair of (i, j), P (never within) on the diagonal.
    ``rng`` (B, N, 1): agent i's range at [b, i]; ``uniform``: one range per run."""
    if not uniform:  # each agent its own range: compare d_ij with agent i's
        dist = np.full((dpair.shape[0], dpair.shape[1] + 1), np.inf)
        dist[:, :-1] = dpair
        return np.take(dist, square, axis=1) <= rng
    within = np.zeros((dpair.shape[0], dpair.shape[1] + 1), dtype=bool)
    within[:, :-1] = dpair <= rng[:, :1, 0]
    return np.take(within, square, axis=1)
