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

import numpy as np

from world.batch_plan import Graph, Law


def seq_sum(terms: np.ndarray, axis: int) -> np.ndarray:
    """0.0 + t_0 + t_1 + ... along ``axis``, added in order (see the module's docstring)."""
    if terms.shape[axis] == 0:
        return np.zeros(terms.shape[:axis] + terms.shape[axis + 1:])
    return np.take(np.cumsum(terms, axis=axis), -1, axis=axis) + 0.0


def saturate(x: np.ndarray, m: np.ndarray, lin: np.ndarray, smooth: np.ndarray) -> np.ndarray:
    """``agent.saturation.saturate`` of (B, ...) values; per run the bound m, the smooth
    saturation's linear part lin and whether it is smooth (else the hard clip)."""
    out = np.where(x > m, m, np.where(x < -m, -m, x))
    if not smooth.any():
        return out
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


def gamma(z: np.ndarray, v: np.ndarray, nz: np.ndarray, nv: np.ndarray, g: Graph,
          law: Law) -> np.ndarray:
    """gamma_i of eq. (10) for (B, N, 2) own states and (B, N, Dm, 2) neighbour states."""
    sx = seq_sum(np.where(g.nb_on, nz + g.c, 0.0), axis=2)
    e = g.n_in * z - sx
    sv = seq_sum(np.where(g.nb_on, nv, 0.0), axis=2)
    inner = saturate(law.eta * e + v, law.M1, law.lin1, law.smooth_sat)
    return -saturate(g.n_in * v - sv + inner, law.M2, law.lin2, law.smooth_sat)


def _pick(law_field: np.ndarray, runs: np.ndarray | slice) -> np.ndarray:
    return law_field[runs]


def rvf(z, others, present, law: Law, runs) -> tuple[np.ndarray, np.ndarray]:
    """beta_i of eqs. (12)-(14) for the runs ``runs``: z (b, N, 2), others (b, N, N, 2) what
    agent i knows of j's position, present (b, N, N) whether i avoids j at all."""
    p = others[..., 0] - z[:, :, None, 0]
    q = others[..., 1] - z[:, :, None, 1]
    dist = np.sqrt(p * p + q * q)
    D, band = _pick(law.D, runs), _pick(law.band, runs)
    on = dist <= D
    w = np.ones_like(dist)
    smooth = (band > 0.0).reshape(-1)
    if smooth.any():
        s = (D - dist) / np.where(band > 0.0, band, 1.0)
        ws = np.where(dist >= D, 0.0, np.where(dist <= _pick(law.D_minus_band, runs), 1.0,
                                               s * s * (3.0 - 2.0 * s)))
        sel = np.broadcast_to(smooth[:, None, None], dist.shape)
        w = np.where(sel, ws, w)
        on = np.where(sel, ws > 0.0, on)
    on &= present
    bx = seq_sum(np.where(on, w * (p - q), 0.0), axis=2)
    by = seq_sum(np.where(on, w * (p + q), 0.0), axis=2)
    eps = _pick(law.epsilon, runs)[..., 0]
    return np.stack((-eps * bx, -eps * by), axis=-1), on


def rpa(z, others, present, law: Law, runs) -> tuple[np.ndarray, np.ndarray]:
    """The repulsive potential comparison (``agent.avoidance.rpa``) for the runs ``runs``."""
    p = others[..., 0] - z[:, :, None, 0]
    q = others[..., 1] - z[:, :, None, 1]
    dist = np.sqrt(p * p + q * q)
    D = _pick(law.D, runs)
    on = (dist <= D) & present
    push = on & (dist > 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = _pick(law.rpa_gain, runs) * (1.0 / dist - 1.0 / D) / (dist * dist) / dist
    bx = seq_sum(np.where(push, s * -p, 0.0), axis=2)
    by = seq_sum(np.where(push, s * -q, 0.0), axis=2)
    return np.stack((bx, by), axis=-1), on


def repulsion(z, others, present, law: Law) -> tuple[np.ndarray, np.ndarray]:
    """beta (B, N, 2) and delta_ij on (B, N, N) for each run's method (rvf, rpa, none)."""
    b, n = z.shape[0], z.shape[1]
    beta = np.zeros((b, n, 2))
    on = np.zeros((b, n, n), dtype=bool)
    for kind, fn in ((law.rvf, rvf), (law.rpa, rpa)):
        if kind.all():
            return fn(z, others, present, law, slice(None))
        if kind.any():
            runs = np.flatnonzero(kind)
            beta[runs], on[runs] = fn(z[runs], others[runs], present[runs], law, runs)
    return beta, on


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


def sensed(z: np.ndarray, rng: np.ndarray) -> np.ndarray:
    """(B, N, N): z_j within range of z_i (``agent.sensing.within``), i != j."""
    p = z[:, None, :, 0] - z[:, :, None, 0]
    q = z[:, None, :, 1] - z[:, :, None, 1]
    with np.errstate(over="ignore", invalid="ignore"):
        inside = np.sqrt(p * p + q * q) <= rng
    n = z.shape[1]
    inside[:, np.arange(n), np.arange(n)] = False
    return inside
