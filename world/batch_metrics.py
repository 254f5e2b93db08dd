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
from world.batch_plan import Plan


class _First:
    """Per run, the first (step, agent) at which a (B, N) condition held, and how many."""

    def __init__(self, b: int) -> None:
        self.k = np.full(b, -1, dtype=np.int64)
        self.i = np.zeros(b, dtype=np.int64)
        self.count = np.zeros(b, dtype=np.int64)

    def update(self, k: int, mask: np.ndarray) -> None:
        hit = mask.any(axis=1)
        new = hit & (self.k < 0)
        if new.any():
            self.k[new] = k
            self.i[new] = mask[new].argmax(axis=1)
        self.count += mask.sum(axis=1)

    def hit(self, b: int) -> audit_mod.Hit | None:
        k = int(self.k[b])
        return None if k < 0 else audit_mod.Hit(k, int(self.i[b]), int(self.count[b]))


class Streams:
    """The engine's observer that keeps what the summaries need (see world/batch_engine.py)."""

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        B, N = plan.b, plan.n
        scs = plan.scenarios
        self.pairs = metrics.pairs(N)
        P = len(self.pairs)
        self.d = np.array([s.control.d for s in scs])[:, None]
        self.tol = np.array([s.convergence_tol for s in scs])
        self.M1bar = np.array([s.control.M1bar for s in scs])[:, None, None]
        self.D = plan.law.D[:, :, 0]
        self.band = plan.law.band[:, :, 0]
        self.D_minus_band = plan.law.D_minus_band[:, :, 0]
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
        self.delta = None
        self.absu = np.zeros((B, 2))
        self.normu = np.zeros(B)
        self.switches = np.zeros(B, dtype=np.int64)
        self.prev_active = np.zeros((B, N, N), dtype=bool)
        self.prev_u = None
        self.tv = np.zeros(B)
        self.amax_steps = np.zeros(B, dtype=np.int64)
        self.amax_agent_steps = np.zeros(B, dtype=np.int64)
        self._audit_tables(plan)
        self.z_final = None

    def _audit_tables(self, plan: Plan) -> None:
        """For the RVF runs: at which rho epsilon is not above Theorem 3's bound; below
        Theorem 2's."""
        B, N = plan.b, plan.n
        self.bad_rho = np.zeros((B, N + 1), dtype=bool)  # rho = 0 .. N - 1 (and N: never)
        for b, sc in enumerate(plan.scenarios):
            p = sc.control
            if p.method != "rvf":
                continue
            for r in range(1, N):
                self.bad_rho[b, r] = p.epsilon <= bounds.theorem3(p.D, p.d, p.M1, p.M2, r,
                                                                  p.alpha)
        self.below3 = _First(B)
        self.rho_met = np.zeros((B, N + 1), dtype=bool)
        self.below3_rho = np.zeros(B, dtype=np.int64)
        self.single = _First(B)
        self.amax_rvf = _First(B)

    def state(self, k: int, z: np.ndarray, v: np.ndarray, dpair: np.ndarray) -> None:
        if dpair.shape[1]:
            self._closest(k, dpair)
            self._jumps(k, dpair)
        e = metrics.position_errors_of(z, self.plan.scenarios[0])
        self.err = np.abs(e).reshape(e.shape[0], -1).max(axis=1)
        self.last_above = np.where(self.err >= self.tol, k, self.last_above)
        self.speed = np.maximum(self.speed, metrics.norms(v).max(axis=1))
        av = np.abs(v)
        self.vmax = np.maximum(self.vmax, av.reshape(av.shape[0], -1).max(axis=1))
        self.fast.update(k, (av > self.M1bar).any(axis=2))
        if k == self.plan.steps:
            self.z_final = z.copy()

    def _closest(self, k: int, dpair: np.ndarray) -> None:
        m = dpair.min(axis=1)
        better = m < self.best
        if better.any():
            self.best = np.where(better, m, self.best)
            self.best_k[better] = k
            self.best_q[better] = dpair[better].argmin(axis=1)
        self.pair_min = np.minimum(self.pair_min, dpair)
        self.pair_first = np.where((self.pair_first < 0) & (dpair <= self.d), k,
                                   self.pair_first)

    def _jumps(self, k: int, dist: np.ndarray) -> None:
        """``metrics.jumps(metrics.delta_series(...))``: the step switch's 0/1, or the smooth
        switch (``agent.avoidance.smooth_delta``) element by element."""
        delta = (dist <= self.D).astype(float)
        if self.smooth.any():
            s = (self.D - dist) / np.where(self.band > 0.0, self.band, 1.0)
            ws = np.where(dist >= self.D, 0.0, np.where(dist <= self.D_minus_band, 1.0,
                                                        s * s * (3.0 - 2.0 * s)))
            delta = np.where(self.smooth[:, None], ws, delta)
        if self.delta is not None:
            self.jumps += (np.abs(delta - self.delta) >= 0.5).sum(axis=1)
        self.delta = delta

    def step(self, k: int, u: np.ndarray, gamma: np.ndarray, beta: np.ndarray,
             active: np.ndarray, amax: np.ndarray) -> None:
        au = np.abs(u)
        self.absu = np.maximum(self.absu, au.max(axis=1))
        self.normu = np.maximum(self.normu, metrics.norms(u).max(axis=1))
        self.switches += (active != self.prev_active).sum(axis=(1, 2))
        self.prev_active = active
        if self.prev_u is not None:  # metrics.total_variation's order: step, then agent
            d = metrics.norms(u - self.prev_u)
            for i in range(d.shape[1]):
                self.tv = self.tv + d[:, i]
        self.prev_u = u.copy()
        some = amax.any(axis=1)
        self.amax_steps += some
        self.amax_agent_steps += amax.sum(axis=1)
        rho = active.sum(axis=2)
        below = np.take_along_axis(self.bad_rho, rho, axis=1)
        new = below.any(axis=1) & (self.below3.k < 0)
        self.below3.update(k, below)
        if new.any():
            self.below3_rho[new] = rho[new, self.below3.i[new]]
        if below.any():
            b, i = np.nonzero(below)
            self.rho_met[b, rho[b, i]] = True
        self.single.update(k, rho == 1)
        self.amax_rvf.update(k, amax & active.any(axis=2))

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
        out["audit"] = audit_mod.audit_from(self._facts(b), sc, t, out["min_distance"])
        return out

    def _facts(self, b: int) -> audit_mod.Facts:
        rvf = self.plan.scenarios[b].control.method == "rvf"
        below3 = self.below3.hit(b) if rvf else None
        return audit_mod.Facts(
            below3=below3, below3_rho=int(self.below3_rho[b]) if below3 else 0,
            rho_met=tuple(np.flatnonzero(self.rho_met[b]).tolist()) if rvf else (),
            single=self.single.hit(b) if rvf else None,
            amax_rvf=self.amax_rvf.hit(b) if rvf else None,
            fast=self.fast.hit(b), vmax=float(self.vmax[b]))
