"""Metrics of a run, computed from its trajectory alone.

formation error(t) = max_i,c |ztilde_i,c(t)|, the largest component of ztilde = (L x I2) z - c
(eq. 6), computed from the true states. Convergence is the first time after which it stays
below the scenario's tolerance.

Every formula here is written so that numpy gives the same bits whatever the array's shape
(the batched engine, world/batch/metrics.py, computes them step by step for many runs at
once): norms are sqrt(x x + y y), never hypot (whose last bit differs between math, numpy's
SIMD and scalar loops), and sums run in an explicit order (never numpy's pairwise sum).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from world.audit import audit
from world.scenario import Scenario, target_shape
from world.trajectory import Trajectory


def memory_needed(n: int, steps: int) -> int:
    """About how many bytes a run of ``n`` agents over ``steps`` steps holds at its peak: its
    trajectory (81 n + n^2 bytes a step, world/trajectory.py) and the pairwise arrays of its
    summary below (measured: 28 n^2 bytes a step for 100 agents), with a margin."""
    return (steps + 1) * (32 * n * n + 100 * n)


def pairs(n: int) -> list[tuple[int, int]]:
    return [(i, j) for i in range(n) for j in range(i + 1, n)]


def norms(a: np.ndarray) -> np.ndarray:
    """||a|| over the last axis (of length 2), as sqrt(x x + y y)."""
    x, y = a[..., 0], a[..., 1]
    return np.sqrt(x * x + y * y)


def pairwise_distances(z: np.ndarray) -> np.ndarray:
    """(..., P) distances for the pairs of ``pairs(n)``, z of shape (..., n, 2)."""
    n = z.shape[-2]
    if n < 2:
        return np.zeros((*z.shape[:-2], 0))
    i, j = np.triu_indices(n, k=1)
    return norms(z[..., i, :] - z[..., j, :])


def error_parts(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The formation graph as eq. (6) reads it: per agent i, the indices of its neighbours
    j (sorted by id, as the agent sums them) padded with n (a zero agent), the c_ji
    (0 for padding), shape (n, W, 2), and n_i."""
    index = {a: k for k, a in enumerate(scenario.ids)}
    nbrs = [scenario.neighbours_of(a) for a in scenario.ids]
    n, width = len(nbrs), max((len(x) for x in nbrs), default=0)
    at = np.full((n, width), n)
    c = np.zeros((n, width, 2))
    for i, row in enumerate(nbrs):
        for d, (j, cj) in enumerate(row):
            at[i, d], c[i, d] = index[j], cj
    return at, c, np.array([float(len(x)) for x in nbrs])


def error_component(zc: np.ndarray, at: np.ndarray, cc: np.ndarray, n_in: np.ndarray
                    ) -> np.ndarray:
    """One coordinate of ztilde_i = n_i z_i - sum_{j in N_i} (z_j + c_ji) (eq. 6) for zc of
    shape (..., n), summed in the agent's order (agent.formation.position_error); the
    padding adds 0.0 + 0.0 to a sum that began at +0.0: the same bits."""
    padded = np.concatenate((zc, np.zeros(zc.shape[:-1] + (1,))), axis=-1)
    s = np.zeros(zc.shape)
    for d in range(at.shape[1]):
        s = s + (np.take(padded, at[:, d], axis=-1) + np.ascontiguousarray(cc[:, d]))
    return n_in * zc - s


def position_errors_of(z: np.ndarray, scenario: Scenario) -> np.ndarray:
    """ztilde (eq. 6) for z of shape (..., n, 2), coordinate by coordinate."""
    at, c, n_in = error_parts(scenario)
    return np.stack([error_component(z[..., x], at, c[..., x], n_in) for x in (0, 1)],
                    axis=-1)


def position_errors(traj: Trajectory, scenario: Scenario) -> np.ndarray:
    """ztilde over time, (K+1, n, 2), from the true states (eq. 6)."""
    return position_errors_of(traj.z, scenario)


def formation_error(traj: Trajectory, scenario: Scenario) -> np.ndarray:
    """max |ztilde component| over time, (K+1,)."""
    e = position_errors(traj, scenario)
    return np.abs(e).reshape(e.shape[0], -1).max(axis=1)


def convergence_time(err: np.ndarray, tol: float, dt: float) -> float | None:
    """First time after which ``err`` stays below ``tol``; None if it ends above."""
    above = np.flatnonzero(err >= tol)
    return convergence_after(int(above[-1]) if above.size else -1, err.size, dt)


def convergence_after(last: int, size: int, dt: float) -> float | None:
    """The convergence time of a series of ``size`` errors whose last one at or above the
    tolerance is at index ``last`` (-1: none)."""
    if last < 0:
        return 0.0
    if last == size - 1:
        return None
    return round((last + 1) * dt, 9)


def switches(active: np.ndarray) -> int:
    """On/off transitions of every delta_ij (each agent's own view), starting from off."""
    if active.size == 0:
        return 0
    padded = np.concatenate([np.zeros((1, *active.shape[1:]), dtype=bool), active])
    return int(np.count_nonzero(padded[1:] != padded[:-1]))


def switch_distances(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """(P,) each pair's smaller and larger D (pairs of ``pairs(n)``): where the repulsion
    of one of the two, then of both, switches on (equal unless the team is heterogeneous)."""
    D = np.array([p.D for p in scenario.laws], dtype=float)
    i, j = np.triu_indices(len(D), k=1)
    return np.minimum(D[i], D[j]), np.maximum(D[i], D[j])


def delta_series(z: np.ndarray, scenario: Scenario) -> np.ndarray:
    """delta over time for every pair, (K+1, P + P2), from the true positions, with the
    scenario's switch (eq. 13's step or the smooth one): at each pair's smaller D, then at
    the larger D of the P2 pairs whose agents' D differ (a heterogeneous team)."""
    from agent.avoidance import smooth_delta

    p = scenario.control
    dist = pairwise_distances(z)
    lo, hi = switch_distances(scenario)
    two = lo != hi
    if two.any():
        dist, lo = np.concatenate((dist, dist[:, two]), axis=1), np.concatenate((lo, hi[two]))
    if p.switch == "smooth":
        return np.vectorize(lambda x, D: smooth_delta(x, D, p.switch_band))(dist, lo) \
            if dist.size else dist
    return (dist <= lo).astype(float)


def jumps(delta: np.ndarray) -> int:
    """Steps at which some delta_ij jumped by 1/2 or more: discontinuities of the control."""
    if delta.shape[0] < 2:
        return 0
    return int(np.count_nonzero(np.abs(np.diff(delta, axis=0)) >= 0.5))


def total_variation(u: np.ndarray) -> float:
    """sum over steps and agents of ||u_i(k+1) - u_i(k)|| [m/s^2]: how much the input moves."""
    if u.shape[0] < 2:
        return 0.0
    # step by step, agent by agent: the order a streaming sum (world/batch/metrics.py) keeps
    return float(np.cumsum(norms(np.diff(u, axis=0)).ravel())[-1])


def shape_error(z_final: np.ndarray, scenario: Scenario) -> float:
    """Largest deviation [m] of the final formation from the one the c_ji describe, both
    centred on their mean (the formation is only defined up to a translation)."""
    target, _ = target_shape(scenario)
    return float(np.max(np.abs((z_final - z_final.mean(axis=0)) - target)))


def _closest(traj: Trajectory, d: np.ndarray, t: np.ndarray) -> dict[str, Any]:
    """The closest approach (its first occurrence) and every pair that came within its own
    safety distance d_ab (``d``, (P,): the paper's d for every pair of a team without radii)."""
    ids = traj.ids
    dist = pairwise_distances(traj.z)
    prs = pairs(len(ids))
    if not dist.shape[1]:
        return {"min_distance": None, "min_distance_time": None, "min_distance_pair": None,
                "collisions": []}
    k, q = np.unravel_index(int(np.argmin(dist)), dist.shape)
    collisions = []
    closest = dist.min(axis=0)
    for q2 in np.flatnonzero(closest <= d):  # only the pairs that came within d (2M for 2000)
        a, b = prs[q2]
        inside = np.flatnonzero(dist[:, q2] <= d[q2])
        collisions.append({"pair": [ids[a], ids[b]], "first_time": float(t[inside[0]]),
                           "min_distance": float(closest[q2])})
    return {"min_distance": float(dist[k, q]), "min_distance_time": float(t[k]),
            "min_distance_pair": [ids[prs[q][0]], ids[prs[q][1]]], "collisions": collisions}


def finite_steps(traj: Trajectory) -> int | None:
    """The number of steps before the first non-finite state or input (None: all finite)."""
    bad_z = np.flatnonzero(~(np.isfinite(traj.z).all(axis=(1, 2))
                             & np.isfinite(traj.v).all(axis=(1, 2))))
    bad_u = np.flatnonzero(~np.isfinite(traj.u).all(axis=(1, 2)))
    cuts = [int(bad_z[0]) - 1] if bad_z.size else []
    cuts += [int(bad_u[0])] if bad_u.size else []
    return max(min(cuts), 0) if cuts else None


def summarize(traj: Trajectory, scenario: Scenario) -> dict[str, Any]:
    """The run's summary: the keys of ``formation simulate --json``. A trajectory that holds
    a NaN or an infinity is summarized up to it only, says so in ``error``, and never
    counts as converged."""
    k = finite_steps(traj)
    if k is not None:
        out = summarize(traj.truncated(k), scenario)
        out.update(error=f"the trajectory is not finite from step {k + 1} on; only steps 0 to "
                   f"{k} are summarized", converged=False, convergence_time=None)
        return out
    ids, dt, p = traj.ids, traj.dt, scenario.control
    t = np.round(traj.t, 9)  # k dt, without the binary rounding noise in what users read
    out: dict[str, Any] = {
        "scenario": scenario.name,
        "method": p.method,
        "agents": len(ids),
        "steps": traj.steps,
        "dt": dt,
        "duration": traj.steps * dt,
        "epsilon": p.epsilon,
    }
    out.update(_closest(traj, scenario.pair_safety(), t))
    err = formation_error(traj, scenario)
    conv = convergence_time(err, scenario.convergence_tol, dt)
    out["converged"] = conv is not None
    out["convergence_time"] = conv
    out["convergence_tol"] = scenario.convergence_tol
    out["final_formation_error"] = float(err[-1])
    out["shape_error"] = shape_error(traj.z[-1], scenario)
    absu = np.abs(traj.u)
    out["max_abs_u"] = float(absu.max()) if absu.size else 0.0
    out["max_abs_u_xy"] = [float(absu[..., 0].max()), float(absu[..., 1].max())] \
        if absu.size else [0.0, 0.0]
    out["max_norm_u"] = float(norms(traj.u).max()) if absu.size else 0.0
    out["max_speed"] = float(norms(traj.v).max())
    out["rvf_switches"] = switches(traj.active)
    out["rvf_jumps"] = jumps(delta_series(traj.z, scenario)) if p.method != "none" else 0
    out["u_total_variation"] = total_variation(traj.u)
    out["amax_active_time"] = float(np.count_nonzero(traj.amax.any(axis=1)) * dt)
    out["amax_active_agent_time"] = float(np.count_nonzero(traj.amax) * dt)
    if traj.stats:
        out["messages_lost"] = dict(traj.stats.get("lost", {}))
    out["warnings"] = list(scenario.warnings)
    out["audit"] = audit(traj, scenario, out["min_distance"], kept=not out["collisions"])
    return out
