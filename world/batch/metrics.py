"""The summary of B runs (``world.metrics.summarize``, the audit included), streamed step by
step as the engine goes, so that no trajectory is kept (1000 ten-agent runs of 60 s would
hold 5 GB).

Each quantity is the reference's: the same per-element formulas (world/metrics.py writes
them so that numpy gives the same bits for any array shape), reductions that do not depend
on order (max, min, counts, first occurrences in the reference's row-major order) and the
one sum over steps (the input's total variation) added in the reference's order: step by
step, agent by agent.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agent import bounds
from world import audit as audit_mod
from world import metrics
from world.batch.law import Active
from world.batch.plan import Plan
from world.scenario import team

CHUNK = 64  # steps kept before the metrics are brought up to date: one op per chunk, not per
# step (at a few hundred runs, numpy's cost per call, not the arithmetic, is what counts)


def _any_last(x: np.ndarray) -> np.ndarray:
    """x.any(axis=-1) for a short last axis, one op per column (numpy's reductions along a
    short last axis cost per row)."""
    out = x[..., 0].copy()
    for c in range(1, x.shape[-1]):
        out |= x[..., c]
    return out


def _max_last(x: np.ndarray) -> np.ndarray:
    """x.max(axis=-1) for a short last axis (see ``_any_last``); max does not depend on the
    order."""
    out = x[..., 0].copy()
    for c in range(1, x.shape[-1]):
        out = np.maximum(out, x[..., c])
    return out


class _First:
    """Per run, the first (step, agent) at which a condition held (row-major: the earliest
    step, then the lowest agent index, as np.argwhere), and at how many it held."""

    def __init__(self, b: int) -> None:
        self.k = np.full(b, -1, dtype=np.int64)
        self.i = np.zeros(b, dtype=np.int64)
        self.count = np.zeros(b, dtype=np.int64)

    def update(self, ks: np.ndarray, mask: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Take a chunk's (T, B, N) mask of the steps ``ks``; returns the runs whose first
        hit it holds, and each run's first hit in it (t, i)."""
        T, B, N = mask.shape
        some = _any_last(mask)  # (T, B)
        t = some.argmax(axis=0)
        runs = np.arange(B)
        i = mask[t, runs].argmax(axis=1)
        new = some[t, runs] & (self.k < 0)
        self.k[new] = ks[t[new]]
        self.i[new] = i[new]
        self.count += mask.sum(axis=0).sum(axis=1)
        return new, t, i

    def hit(self, b: int) -> audit_mod.Hit | None:
        k = int(self.k[b])
        return None if k < 0 else audit_mod.Hit(k, int(self.i[b]), int(self.count[b]))


class _Buffer:
    """The last steps' arrays, step-major ((T, B, ...), each step one contiguous copy), kept
    until a chunk is full."""

    def __init__(self, b: int, shapes: dict[str, tuple[tuple[int, ...], type]]) -> None:
        self.arrays = {name: np.zeros((CHUNK, b, *shape), dtype=dt)
                       for name, (shape, dt) in shapes.items()}
        self.ks = np.zeros(CHUNK, dtype=np.int64)
        self.used = 0

    def put(self, k: int, **values: np.ndarray) -> bool:
        """Keep step k's values; True when the chunk is full."""
        t = self.used
        for name, x in values.items():
            self.arrays[name][t] = x
        self.ks[t] = k
        self.used += 1
        return self.used == CHUNK

    def take(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The chunk's steps and arrays (views, valid until the next ``put``)."""
        t, self.used = self.used, 0
        return self.ks[:t].copy(), {name: a[:t] for name, a in self.arrays.items()}


class Streams:
    """The engine's observer that keeps what the summaries need (see world/batch/engine.py)."""

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        B, N = plan.b, plan.n
        scs = plan.scenarios
        self.pairs = metrics.pairs(N)
        self.nn = N * N
        P = len(self.pairs)
        self.parts = metrics.error_parts(scs[0])
        # per-run values shaped to broadcast against a chunk's (T, B, ...) arrays
        self.d = np.array([s.pair_safety() for s in scs]).reshape(B, P)  # each pair's d_ab
        self.tol = np.array([s.convergence_tol for s in scs])
        self.M1bar = np.array([audit_mod.m1bar(s) for s in scs])  # (B, N): each agent's own
        # each pair's smaller and larger D (metrics.delta_series), (B, P)
        lo, hi = zip(*(metrics.switch_distances(s) for s in scs), strict=True)
        self.D, self.D_hi = np.array(lo).reshape(B, P), np.array(hi).reshape(B, P)
        self.two = self.D != self.D_hi  # pairs of agents whose D differ
        self.band = plan.law.band[:, :, 0]
        self.smooth = (self.band > 0.0).reshape(-1)
        self.best = np.full(B, np.inf)
        self.best_k = np.zeros(B, dtype=np.int64)
        self.best_q = np.zeros(B, dtype=np.int64)
        self.pair_min = np.full((B, P), np.inf)
        self.pair_first = np.full((B, P), -1, dtype=np.int64)
        self.last_above = np.full(B, -1, dtype=np.int64)
        self.err = np.zeros(B)
        self.speed = np.zeros(B)
        self.vmax = np.zeros(B)
        self.fast = _First(B)
        self.jumps = np.zeros(B, dtype=np.int64)
        self.prev_inside = None  # the last state's d_ij <= D (1, B, P)
        self.prev_ws = None  # and its smooth delta_ij, for the smooth switch's runs
        self.absu = np.zeros((B, 2))
        self.normu = np.zeros(B)
        self.switches = np.zeros(B, dtype=np.int64)
        self.prev_on = np.zeros(0, dtype=np.int64)  # the flat indices on at the last step
        self.prev_u = None  # the last step's u, (1, B, N, 2)
        self.tv = np.zeros(B)
        self.amax_steps = np.zeros(B, dtype=np.int64)
        self.amax_agent_steps = np.zeros(B, dtype=np.int64)
        self._audit_tables(plan)
        self.z_final = None
        xy = ((N, 2), float)
        self.states = _Buffer(B, {"z": xy, "v": xy, "dpair": ((P,), float)})
        self.steps = _Buffer(B, {"u": xy, "rho": ((N,), np.int64), "amax": ((N,), bool),
                                 **({"below": ((N,), bool), "partner": ((N,), np.int64)}
                                    if self.r_pass is not None else {})})

    def _audit_tables(self, plan: Plan) -> None:
        """For the RVF runs: at which rho epsilon is not above Theorem 3's bound."""
        B, N = plan.b, plan.n
        self.bad_rho = np.zeros((B, N + 1), dtype=bool)  # rho = 0 .. N - 1 (and N: never)
        for b, sc in enumerate(plan.scenarios):
            p = sc.control
            if p.method != "rvf":
                continue
            for r in range(1, N):
                self.bad_rho[b, r] = p.epsilon <= bounds.theorem3(p.D, p.d, p.M1, p.M2, r,
                                                                  p.alpha)
        self.any_rvf = bool(plan.law.rvf.any())
        # runs of a heterogeneous team: each pair its own bound (audit._below3_pairs):
        # pair (i, j) on fails while rho_i < r_pass[b, i, j]
        self.team = np.array([sc.heterogeneous and sc.control.method == "rvf"
                              for sc in plan.scenarios])
        self.r_pass = None
        if self.team.any():
            r_pass = np.full((B, N, N), N, dtype=np.int64)
            for b in np.flatnonzero(self.team).tolist():
                r_pass[b] = team.rho_pass(plan.scenarios[b])
            self.r_pass = r_pass.reshape(-1)
        self.below3 = _First(B)
        self.below3_partner = np.full(B, -1, dtype=np.int64)
        self.single_partner = np.full(B, -1, dtype=np.int64)
        self.rho_met = np.zeros((B, N + 1), dtype=bool)
        self.below3_rho = np.zeros(B, dtype=np.int64)
        self.single = _First(B)
        self.amax_rvf = _First(B)

    def state(self, k: int, z: np.ndarray, v: np.ndarray, dpair: np.ndarray) -> None:
        full = self.states.put(k, z=z, v=v, dpair=dpair)
        if full or k == self.plan.steps:
            self._states(*self.states.take())
        if k == self.plan.steps:
            self.z_final = z.copy()
            if self.steps.used:
                self._steps(*self.steps.take())

    def step(self, k: int, u: np.ndarray, gamma: np.ndarray, beta: np.ndarray,
             active: Active, amax: np.ndarray) -> None:
        # metrics.switches: the delta_ij that changed since the last step, per run
        changed = np.setxor1d(self.prev_on, active.flat, assume_unique=True)
        self.switches += np.bincount(changed // self.nn, minlength=self.plan.b)
        self.prev_on = active.flat
        extra = self._pairs_below(active) if self.r_pass is not None else {}
        if self.steps.put(k, u=u, rho=active.rho, amax=amax, **extra):
            self._steps(*self.steps.take())

    def _pairs_below(self, active: Active) -> dict[str, np.ndarray]:
        """``audit._below3_pairs`` of one step: (B, N) some pair on was not above its own
        Theorem 3 bound, and the first such partner (-1: none)."""
        B, N = active.rho.shape
        f = active.flat  # sorted by (b, i, j)
        row = f // N
        fail = active.rho.reshape(-1)[row] < self.r_pass[f]
        below = np.zeros(B * N, dtype=bool)
        below[row[fail]] = True
        partner = np.full(B * N, -1, dtype=np.int64)
        rows, first = np.unique(row[fail], return_index=True)
        partner[rows] = (f[fail] % N)[first]
        return {"below": below.reshape(B, N), "partner": partner.reshape(B, N)}

    def _states(self, ks: np.ndarray, a: dict[str, np.ndarray]) -> None:
        z, v, dpair = a["z"], a["v"], a["dpair"]  # (T, B, N, 2), (T, B, N, 2), (T, B, P)
        if dpair.shape[2]:
            self._closest(ks, dpair)
            self._jumps(dpair)
        at, c, n_in = self.parts
        ex = metrics.error_component(z[..., 0], at, c[..., 0], n_in)
        ey = metrics.error_component(z[..., 1], at, c[..., 1], n_in)
        err = _max_last(np.maximum(np.abs(ex), np.abs(ey)))  # (T, B)
        above = err >= self.tol
        last = len(ks) - 1 - above[::-1].argmax(axis=0)
        self.last_above = np.where(above.any(axis=0), ks[last], self.last_above)
        self.err = err[-1]
        vx, vy = v[..., 0], v[..., 1]
        self.speed = np.maximum(self.speed, np.sqrt(vx * vx + vy * vy).max(axis=0).max(axis=1))
        ax, ay = np.abs(vx), np.abs(vy)
        self.vmax = np.maximum(self.vmax, np.maximum(ax, ay).max(axis=0).max(axis=1))
        self.fast.update(ks, (ax > self.M1bar) | (ay > self.M1bar))

    def _closest(self, ks: np.ndarray, dpair: np.ndarray) -> None:
        """The first closest approach (row-major over (step, pair), as np.argmin of the
        reference), each pair's minimum and the first step it came within d."""
        m = dpair.min(axis=2)  # (T, B)
        t = m.argmin(axis=0)
        runs = np.arange(m.shape[1])
        best = m[t, runs]
        better = np.flatnonzero(best < self.best)
        if better.size:
            self.best[better] = best[better]
            self.best_k[better] = ks[t[better]]
            self.best_q[better] = dpair[t[better], better].argmin(axis=1)
        self.pair_min = np.minimum(self.pair_min, dpair.min(axis=0))
        inside = dpair <= self.d
        first = inside.argmax(axis=0)
        new = inside.any(axis=0) & (self.pair_first < 0)
        self.pair_first = np.where(new, ks[first], self.pair_first)

    def _jumps(self, dist: np.ndarray) -> None:
        """``metrics.jumps(metrics.delta_series(...))``: changes of the step switch's 0/1 and,
        for the smooth switch's runs, of ``agent.avoidance.smooth_delta`` by 1/2 or more; at
        each pair's smaller D, and at the larger one where the two agents' D differ."""
        inside = dist <= self.D
        if self.two.any():  # the pairs' larger D, where it is another (the rest: never on)
            inside = np.concatenate((inside, (dist <= self.D_hi) & self.two), axis=2)
        if self.prev_inside is not None:
            inside = np.concatenate((self.prev_inside, inside))
        self.prev_inside = inside[-1:].copy()
        flips = (inside[1:] != inside[:-1]).sum(axis=0).sum(axis=1)
        if self.smooth.any():
            runs = np.flatnonzero(self.smooth)
            ws = self._smooth(dist[:, runs], self.D[runs], self.band[runs])
            if self.two[runs].any():
                hi = self._smooth(dist[:, runs], self.D_hi[runs], self.band[runs])
                ws = np.concatenate((ws, np.where(self.two[runs], hi, 0.0)), axis=2)
            if self.prev_ws is not None:
                ws = np.concatenate((self.prev_ws, ws))
            self.prev_ws = ws[-1:].copy()
            flips[runs] = (np.abs(np.diff(ws, axis=0)) >= 0.5).sum(axis=0).sum(axis=1)
        self.jumps += flips

    @staticmethod
    def _smooth(d: np.ndarray, D: np.ndarray, band: np.ndarray) -> np.ndarray:
        """``agent.avoidance.smooth_delta`` element by element (its operations, its order)."""
        s = (D - d) / band
        return np.where(d >= D, 0.0, np.where(d <= D - band, 1.0, s * s * (3.0 - 2.0 * s)))

    def _steps(self, ks: np.ndarray, a: dict[str, np.ndarray]) -> None:
        u, rho, amax = a["u"], a["rho"], a["amax"]  # (T, B, N, 2), (T, B, N), (T, B, N)
        T, B, N = amax.shape
        ux, uy = u[..., 0], u[..., 1]
        self.absu = np.maximum(self.absu, np.abs(u).max(axis=0).max(axis=1))
        self.normu = np.maximum(self.normu, np.sqrt(ux * ux + uy * uy).max(axis=0).max(axis=1))
        # metrics.total_variation's order: step by step, agent by agent, one after the other
        uu = u if self.prev_u is None else np.concatenate((self.prev_u, u))
        self.prev_u = u[-1:].copy()
        d = metrics.norms(np.diff(uu, axis=0)).transpose(1, 0, 2).reshape(B, -1)
        self.tv = np.cumsum(np.concatenate((self.tv[:, None], d), axis=1), axis=1)[:, -1]
        self.amax_steps += _any_last(amax).sum(axis=0)
        self.amax_agent_steps += amax.sum(axis=0).sum(axis=1)
        if self.any_rvf:
            self._rho(ks, rho, amax, a.get("below"), a.get("partner"))

    def _rho(self, ks: np.ndarray, rho: np.ndarray, amax: np.ndarray, pairs_below, partner
             ) -> None:
        """What the audit's RVF checks read: rho (T, B, N), the agents whose delta_ij was on
        in each agent's view (and, for a heterogeneous team, whether a pair failed)."""
        T, B, N = rho.shape
        runs = np.arange(B)
        below = self.bad_rho.reshape(-1)[runs[:, None] * (N + 1) + rho]
        if pairs_below is not None:
            below = np.where(self.team[None, :, None], pairs_below, below)
        new, t, i = self.below3.update(ks, below)
        self.below3_rho[new] = rho[t[new], runs[new], i[new]]
        if partner is not None:
            self.below3_partner[new] = partner[t[new], runs[new], i[new]]
        tt, b, ii = np.nonzero(below)
        self.rho_met[b, rho[tt, b, ii]] = True
        new, t, i = self.single.update(ks, below & (rho == 1))
        if partner is not None:
            self.single_partner[new] = partner[t[new], runs[new], i[new]]
        self.amax_rvf.update(ks, amax & (rho > 0))

    def summaries(self, lost: dict[str, np.ndarray]) -> list[dict[str, Any]]:
        t = np.round(np.arange(self.plan.steps + 1) * self.plan.dt, 9)
        return [self._summary(b, t, lost) for b in range(self.plan.b)]

    def _closest_of(self, b: int, t: np.ndarray) -> dict[str, Any]:
        ids = self.plan.ids
        if not self.pairs:
            return {"min_distance": None, "min_distance_time": None, "min_distance_pair": None,
                    "collisions": []}
        q = int(self.best_q[b])
        collisions = [{"pair": [ids[a], ids[c]], "first_time": float(t[self.pair_first[b, n]]),
                       "min_distance": float(self.pair_min[b, n])}
                      for n, (a, c) in enumerate(self.pairs) if self.pair_first[b, n] >= 0]
        return {"min_distance": float(self.best[b]),
                "min_distance_time": float(t[self.best_k[b]]),
                "min_distance_pair": [ids[self.pairs[q][0]], ids[self.pairs[q][1]]],
                "collisions": collisions}

    def _summary(self, b: int, t: np.ndarray, lost: dict[str, np.ndarray]) -> dict[str, Any]:
        sc = self.plan.scenarios[b]
        p, dt, steps = sc.control, self.plan.dt, self.plan.steps
        out: dict[str, Any] = {"scenario": sc.name, "method": p.method, "agents": self.plan.n,
                               "steps": steps, "dt": dt, "duration": steps * dt,
                               "epsilon": p.epsilon}
        out.update(self._closest_of(b, t))
        conv = metrics.convergence_after(int(self.last_above[b]), steps + 1, dt)
        out["converged"] = conv is not None
        out["convergence_time"] = conv
        out["convergence_tol"] = sc.convergence_tol
        out["final_formation_error"] = float(self.err[b])
        out["shape_error"] = metrics.shape_error(self.z_final[b], sc)
        out["max_abs_u"] = float(self.absu[b].max())
        out["max_abs_u_xy"] = [float(self.absu[b, 0]), float(self.absu[b, 1])]
        out["max_norm_u"] = float(self.normu[b])
        out["max_speed"] = float(self.speed[b])
        out["rvf_switches"] = int(self.switches[b])
        out["rvf_jumps"] = int(self.jumps[b]) if p.method != "none" else 0
        out["u_total_variation"] = float(self.tv[b])
        out["amax_active_time"] = float(int(self.amax_steps[b]) * dt)
        out["amax_active_agent_time"] = float(int(self.amax_agent_steps[b]) * dt)
        out["messages_lost"] = {ch: int(lost[ch][b]) for ch in ("sense", "peer", "actuate")}
        out["warnings"] = list(sc.warnings)
        out["audit"] = audit_mod.audit_from(self._facts(b), sc, t, out["min_distance"],
                                            kept=not out["collisions"])
        return out

    def _facts(self, b: int) -> audit_mod.Facts:
        rvf = self.plan.scenarios[b].control.method == "rvf"
        below3 = self.below3.hit(b) if rvf else None
        return audit_mod.Facts(
            below3=below3, below3_rho=int(self.below3_rho[b]) if below3 else 0,
            below3_partner=int(self.below3_partner[b]) if below3 and self.team[b] else -1,
            single_partner=int(self.single_partner[b]) if rvf and self.team[b] else -1,
            rho_met=tuple(np.flatnonzero(self.rho_met[b]).tolist()) if rvf else (),
            single=self.single.hit(b) if rvf else None,
            amax_rvf=self.amax_rvf.hit(b) if rvf else None,
            fast=self.fast.hit(b), vmax=float(self.vmax[b]))
