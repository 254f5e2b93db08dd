"""The batched engine's step loop: B runs of one shape stepped together, as world/simulator.py
steps one (its docstring gives the order of a step: sense, beacons, commands, the world).

Each run's state lives in row b of every array; no operation mixes rows, so a run's numbers
are what it would compute alone. The views are the brains' (agent/brain.py): agent i's own
state (with, in sensor mode, the readings that came with it) newest by stamp, the newest
beacon of every peer by its step, and the world's held command newest by stamp, zero
before the first. A message is delivered by its channel's latency (world/batch_hash.py);
what a delayed message carries is read back from a ring of the last ``window`` steps.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from agent.brain import PRIOR
from world import batch_law as law
from world import dynamics
from world.batch_hash import LOST, Channel, Pending, uniforms
from world.batch_plan import Plan


class Observer(Protocol):
    def state(self, k: int, z: np.ndarray, v: np.ndarray) -> None:
        """The true state at step k (k = 0 .. K), (B, N, 2) each."""

    def step(self, k: int, u: np.ndarray, gamma: np.ndarray, beta: np.ndarray,
             active: np.ndarray, amax: np.ndarray) -> None:
        """Step k's applied input u and what every agent's command was made of."""


class _Link:
    """A channel's deliveries into a view of ``shape`` (B, L): the stamps of what each view
    holds, and the ring of what was sent, read back when it is delivered."""

    def __init__(self, ch: Channel, shape: tuple[int, int]) -> None:
        self.ch = ch
        self.stamp = np.full(shape, PRIOR, dtype=np.int64)
        self.pending = None if ch.zero else Pending(ch.window, shape)
        self.lost = np.zeros(shape[0], dtype=np.int64)

    def deliver(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Send step k's messages; (runs, links, ring slots) of the views that get a newer
        message at k, or None when every message is delivered as it is sent."""
        if self.pending is None:
            self.stamp[:] = k
            return None
        due = self.ch.due(k)
        if self.ch.lossy:
            self.lost += ((due == LOST) & self.ch.exists).sum(axis=1)
        self.pending.put(k, due)
        got = self.pending.take(k)
        b, link = np.nonzero(got > self.stamp)
        stamps = got[b, link]
        self.stamp[b, link] = stamps
        return b, link, stamps % self.ch.window


class Engine:
    def __init__(self, plan: Plan) -> None:
        self.p = plan
        B, N = plan.b, plan.n
        self.z, self.v = plan.z0.copy(), plan.v0.copy()
        # own views (sense channel): own state, and in sensor mode the readings with it
        self.own_z, self.own_v = self.z.copy(), self.v.copy()
        self.seen = law.sensed(self.z, plan.range) & plan.sensor[:, None, None]
        self.seen_z = np.broadcast_to(self.z[:, None, :, :], (B, N, N, 2)).copy()
        self.sense = _Link(plan.sense, (B, N))
        w = plan.sense.window
        self.ring_sense = None if plan.sense.zero else (
            np.zeros((w, B, N, 2)), np.zeros((w, B, N, 2)), np.zeros((w, B, N, N), bool),
            np.zeros((w, B, N, N, 2)))
        # peer views: what each receiver heard on each link (the sender's own view)
        self.heard_z = self.z[:, plan.src].copy()
        self.heard_v = self.v[:, plan.src].copy()
        self.peer = _Link(plan.peer, (B, len(plan.links)))
        w = plan.peer.window
        self.ring_own = None if plan.peer.zero else (np.zeros((w, B, N, 2)),
                                                     np.zeros((w, B, N, 2)))
        # the world's held commands (actuate channel)
        self.held = np.zeros((B, N, 2))
        self.act = _Link(plan.actuate, (B, N))
        self.ring_u = None if plan.actuate.zero else np.zeros((plan.actuate.window, B, N, 2))
        self.not_self = ~np.eye(N, dtype=bool)[None]
        self.any_beacons = not plan.sensor.all()
        self.finite = np.ones(B, dtype=bool)  # the reference stops a run that is not

    def run(self, observer: Observer) -> dict[str, np.ndarray]:
        """Step every run to the end; returns the messages each channel lost, per run."""
        with np.errstate(over="ignore", invalid="ignore"):  # a run flying apart: see batch.py
            observer.state(0, self.z, self.v)
            for k in range(self.p.steps):
                self._sense(k)
                self._beacons(k)
                u, g, beta, on, amax = self._commands()
                self._world(k, u)
                observer.step(k, self.held, g, beta, on, amax)
                self.z, self.v = dynamics.step(self.z, self.v, self.held, self.p.dt)
                self.finite &= np.isfinite(self.z).all(axis=(1, 2)) \
                    & np.isfinite(self.v).all(axis=(1, 2))
                observer.state(k + 1, self.z, self.v)
        return {"sense": self.sense.lost, "peer": self.peer.lost, "actuate": self.act.lost}

    def _readings(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """What the range sensor reports at step k: (B, N, N) who is within range of whom and
        the measured positions ([b, i, j]: what i measures of j)."""
        p = self.p
        shape = (p.b, p.n, p.n)
        if not p.sensor.any():
            return np.zeros(shape, dtype=bool), np.broadcast_to(self.z[:, None], shape + (2,))
        seen = law.sensed(self.z, p.range) & p.sensor[:, None, None]
        pos = np.broadcast_to(self.z[:, None, :, :], shape + (2,))
        if p.noise_hash is not None:
            u1, u2 = uniforms(p.noise_hash, k)
            amp = p.noise
            noisy = np.stack((pos[..., 0] + amp * (2.0 * u1 - 1.0),
                              pos[..., 1] + amp * (2.0 * u2 - 1.0)), axis=-1)
            pos = np.where((amp > 0.0)[..., None], noisy, pos)
        return seen, pos

    def _sense(self, k: int) -> None:
        seen, pos = self._readings(k)
        got = self.sense.deliver(k)
        if got is None:
            self.own_z, self.own_v, self.seen, self.seen_z = self.z, self.v, seen, pos
            return
        hz, hv, hs, hp = self.ring_sense
        s = k % self.p.sense.window
        hz[s], hv[s], hs[s], hp[s] = self.z, self.v, seen, pos
        b, i, slot = got
        if b.size:
            self.own_z = self.own_z.copy()
            self.own_v = self.own_v.copy()
            self.own_z[b, i], self.own_v[b, i] = hz[slot, b, i], hv[slot, b, i]
            self.seen[b, i], self.seen_z[b, i] = hs[slot, b, i], hp[slot, b, i]

    def _beacons(self, k: int) -> None:
        src = self.p.src
        got = self.peer.deliver(k)
        if got is None:
            self.heard_z, self.heard_v = self.own_z[:, src], self.own_v[:, src]
            return
        oz, ov = self.ring_own
        s = k % self.p.peer.window
        oz[s], ov[s] = self.own_z, self.own_v
        b, link, slot = got
        if b.size:
            self.heard_z[b, link] = oz[slot, b, src[link]]
            self.heard_v[b, link] = ov[slot, b, src[link]]

    def _commands(self):
        p, g = self.p, self.p.graph
        gam = law.gamma(self.own_z, self.own_v, self.heard_z[:, g.nb], self.heard_v[:, g.nb],
                        g, p.law)
        if self.any_beacons:
            others = np.where(p.sensor[:, None, None, None], self.seen_z,
                              self.heard_z[:, p.others])
            present = np.where(p.sensor[:, None, None], self.seen, self.not_self)
        else:
            others, present = self.seen_z, self.seen
        beta, on = law.repulsion(self.own_z, others, present, p.law)
        u, amax = law.bound_norm(gam + beta, p.law)
        return u, gam, beta, on, amax

    def _world(self, k: int, u: np.ndarray) -> None:
        got = self.act.deliver(k)
        if got is None:
            self.held = u
            return
        s = k % self.p.actuate.window
        self.ring_u[s] = u
        b, i, slot = got
        if b.size:
            self.held = self.held.copy()
            self.held[b, i] = self.ring_u[slot, b, i]
