"""Process stalls (agent/stalls.py) for B runs at once: which processes (every agent, and the
world) are stalled at the current step, stepped with the reference's rule.

At step k a process's own stall starts when u1 < rate dt ((u1, u2) the hash of (seed, 5,
process, -2, k)) and lasts max(1, steps(length(u2))) steps; a shared event happens when
e1 < rate dt ((e1, e2) of (seed, 6, -3, -3, k)) and stalls each process it can hit whose
first uniform of (seed, 6, process, -3, k) is below its share; overlapping stalls merge.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agent.fatehash import CODES, STEP_TOL, link_hash, steps
from agent.latency import WORLD, LatencyModel
from agent.stalls import EVERY, OWN
from world.batch.latency import _Tables, uniforms


class Stalls:
    """The stall state of every run's processes: agents in id order, then the world."""

    def __init__(self, latencies: Sequence[LatencyModel], ids: Sequence[int], dt: float) -> None:
        procs = [*ids, WORLD]
        self.dt = dt
        self.tables = _Tables()
        own = [[lat.stalls.of(p) for p in procs] for lat in latencies]
        shared = [lat.stalls.shared for lat in latencies]
        self.p_own = np.array([[m.rate * dt for m in row] for row in own])
        self.own_table = np.array([[self.tables.add(m.lengths) for m in row] for row in own])
        self.p_shared = np.array([s.rate * dt if not s.is_zero else 0.0 for s in shared])
        self.share = np.array([s.share for s in shared])[:, None]
        self.hits = np.array([[s.hits(p) for p in procs] for s in shared])
        self.shared_table = np.array([self.tables.add(s.lengths) for s in shared])
        seeds = [lat.seed for lat in latencies]
        self.own_hash = np.array([[link_hash(s, CODES["stall"], p, OWN) for p in procs]
                                  for s in seeds], dtype=np.uint64)
        self.event_hash = np.array([link_hash(s, CODES["shared"], EVERY, EVERY) for s in seeds],
                                   dtype=np.uint64)
        self.hit_hash = np.array([[link_hash(s, CODES["shared"], p, EVERY) for p in procs]
                                  for s in seeds], dtype=np.uint64)
        self.any_own = bool((self.p_own > 0).any())
        self.any_shared = bool((self.p_shared > 0).any())
        self.on = self.any_own or self.any_shared
        self.left = np.zeros(self.p_own.shape, dtype=np.int64)
        self.longest = max((max(1, steps(max(t.values), dt)) for t, *_ in self.tables.items),
                           default=0) if self.on else 0

    def step(self, k: int) -> np.ndarray:
        """(B, N + 1) bool: who is stalled at step k (call once per step, in order)."""
        length = np.zeros(self.left.shape, dtype=np.int64)
        if self.any_own:
            u1, u2 = uniforms(self.own_hash, k)
            start = u1 < self.p_own
            if start.any():
                length = np.where(start, self._lengths(np.where(start, self.own_table, -1), u2),
                                  0)
        if self.any_shared:
            e1, e2 = uniforms(self.event_hash, k)
            event = e1 < self.p_shared
            if event.any():
                ev_len = self._lengths(np.where(event, self.shared_table, -1), e2)
                hit = (uniforms(self.hit_hash, k)[0] < self.share) & self.hits & event[:, None]
                length = np.maximum(length, np.where(hit, ev_len[:, None], 0))
        self.left = np.maximum(self.left - 1, length)
        return self.left > 0

    def _lengths(self, which: np.ndarray, u: np.ndarray) -> np.ndarray:
        """max(1, steps(table.draw(u))) where ``which`` names a table."""
        seconds = np.zeros(which.shape)
        self.tables.draw(which, u, seconds)
        n = np.ceil(seconds / self.dt - STEP_TOL)
        return np.maximum(n, 1.0).astype(np.int64)

