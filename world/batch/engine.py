"""The batched engine's step loop: B runs of one shape stepped together, as world/simulator.py
steps one (its docstring gives the order of a step: sense, beacons, commands, the world).

Each run's state lives in row b of every array; no operation mixes rows, so a run's numbers
are what it would compute alone. The views are the brains' (agent/brain.py): agent i's own
state (with, in sensor mode, the readings that came with it) newest by stamp, the newest
beacon of every peer by its step, and the world's held command newest by stamp, zero
before the first. A message is delivered by its channel's latency (world/batch/latency.py);
what a delayed message carries is read back from a ring of the last ``window`` steps.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from agent.brain import PRIOR
from world import dynamics
from world.batch import law
from world.batch.latency import LOST, Channel, Pending, uniforms
from world.batch.plan import Plan


class Observer(Protocol):
    def state(self, k: int, z: np.ndarray, v: np.ndarray, dpair: np.ndarray) -> None:
        """The true state at step k (k = 0 .. K), (B, N, 2) each, and the (B, P) distances
        of the pairs i < j (``world.metrics.pairwise_distances``)."""

    def step(self, k: int, u: np.ndarray, gamma: np.ndarray, beta: np.ndarray,
             active: law.Active, amax: np.ndarray) -> None:
        """Step k's applied input u and what every agent's command was made of."""


class _Link:
    """A channel's deliveries into views of ``shape`` (B, L): the stamp of what each view
    holds, and rings of the last ``ring`` steps' messages, read back when delivered.
    ``source[b, l]`` is the row of a ring step's (B * S, 2) values that link l of run b
    carries (S values per run: the senders'). ``ends`` are the sending and receiving process
    of each link (world/batch/stalls.py's numbering): a stalled sender's message is lost, and
    what is due to a stalled receiver waits until it wakes (the newest by stamp)."""

    def __init__(self, ch: Channel, shape: tuple[int, int], source: np.ndarray,
                 width: int, values: int, ends: tuple[np.ndarray, np.ndarray],
                 longest_stall: int) -> None:
        self.ch = ch
        self.stamp = np.full(shape, PRIOR, dtype=np.int64)
        self.pending = None if ch.zero else Pending(ch.window, shape)
        self.lost = np.zeros(shape[0], dtype=np.int64)
        self.source = source
        self.src, self.dst = ends
        self.carry = np.full(shape, LOST, dtype=np.int64)  # due to a stalled receiver
        self.ring = ch.window + longest_stall  # what is read back is at most this old
        self.rows = shape[0] * width  # rows of one ring step
        self.rings = [] if ch.zero else [np.zeros((self.ring * self.rows, 2))
                                         for _ in range(values)]
        # link l of run b carries row cols[l] of run b's senders (source = b * width + cols):
        # a message of this step is read from the sent arrays, not the ring; with the
        # receiver's own row (sense, actuate) the sent array is the view's shape itself
        self.cols = source[0]
        self.own_rows = width == shape[1] and bool(
            (source == np.arange(self.rows).reshape(shape)).all())

    def deliver(self, k: int, stalled: np.ndarray | None, *sent: np.ndarray) -> None:
        """Send step k's messages (``sent``: (B, S, 2) arrays) and find what reaches each
        view at k (``update`` copies it in); ``stalled``: (B, N + 1) who is stalled at k."""
        due = self.ch.due(k)
        if stalled is not None:
            due = np.where(stalled[:, self.src], LOST, due)  # a stalled process sends nothing
        if stalled is not None or self.ch.lossy:
            self.lost += ((due == LOST) & self.ch.exists).sum(axis=-1)
        s = k % self.ring
        for ring, x in zip(self.rings, sent, strict=True):
            ring[s * self.rows:(s + 1) * self.rows] = x.reshape(self.rows, 2)
        if self.ch.at_once:  # every message due now: what is delivered is what was sent
            got = due
        else:
            self.pending.put(k, due)
            got = self.pending.take(k)
        if stalled is not None:  # a stalled receiver takes what is due when it wakes
            asleep = stalled[:, self.dst]
            both = np.maximum(self.carry, got)
            self.carry = np.where(asleep, both, LOST)
            got = np.where(asleep, LOST, both)
        self.newer = (got > self.stamp)[..., None]
        self.stamp = np.maximum(self.stamp, got)
        self.k, self.sent, self.got = k, sent, got
        if not self.ch.at_once:
            self.at = (got % self.ring) * self.rows + self.source

    def update(self, *views: np.ndarray) -> None:
        """Copy into ``views`` ((B, L, 2), one per value sent) what reached them at this
        step, where it is newer than what they hold (newest by stamp)."""
        if self.ch.at_once:
            # what was sent now comes from the sent arrays; only what a receiver waking from a
            # stall takes from earlier steps is read back from the ring (the same values)
            now = (self.got == self.k)[..., None]
            old = np.nonzero(self.newer[..., 0] & ~now[..., 0])
            at = (self.got[old] % self.ring) * self.rows + self.source[old] if old[0].size \
                else None
            for ring, x, view in zip(self.rings, self.sent, views, strict=True):
                np.copyto(view, x if self.own_rows else np.take(x, self.cols, axis=1),
                          where=now)
                if at is not None:
                    view[old] = ring[at]
            return
        for ring, view in zip(self.rings, views, strict=True):
            np.copyto(view, np.take(ring, self.at, axis=0), where=self.newer)


class Engine:
    def __init__(self, plan: Plan) -> None:
        self.p = plan
        B, N = plan.b, plan.n
        self.z, self.v = plan.z0.copy(), plan.v0.copy()
        self.pi, self.pj = np.triu_indices(N, k=1)
        self.square = np.full((N, N), len(self.pi), dtype=np.int64)
        self.square[self.pi, self.pj] = self.square[self.pj, self.pi] = np.arange(len(self.pi))
        self.dpair = law.pair_distances(self.z, self.pi, self.pj)
        own = np.arange(B)[:, None] * N + np.arange(N)[None, :]  # (B, N): run b's agent i
        # own views (sense channel): own state, and in sensor mode the readings with it
        self.own_z, self.own_v = self.z.copy(), self.v.copy()
        self.seen = law.sensed(self.dpair, plan.range, self.square, plan.range_uniform) \
            & plan.sensor[:, None, None]
        self.seen_z = np.broadcast_to(self.z[:, None, :, :], (B, N, N, 2)).copy()
        st = plan.stalls
        longest = st.longest if st.on else 0
        agents, world = np.arange(N), np.full(N, N)
        self.sense = _Link(plan.sense, (B, N), own, N, 2, (world, agents), longest)
        w = self.sense.ring
        # what was sensed with each state, for the runs in sensor mode (none: no ring)
        # (without noise what i measures of j is z_j itself: the ring keeps z, (B, N, 2), not
        # the (B, N, N, 2) readings)
        self.exact_readings = plan.noise_hash is None
        self.ring_seen = None if plan.sense.zero or not plan.sensor.any() else (
            np.zeros((w, B, N, N), bool),
            np.zeros((w, B, N, 2) if self.exact_readings else (w, B, N, N, 2)))
        # peer views: what each receiver heard on each link (the sender's own view)
        L = len(plan.links)
        self.heard_z, self.heard_v = self.z[:, plan.src].copy(), self.v[:, plan.src].copy()
        self.peer = _Link(plan.peer, (B, L), np.arange(B)[:, None] * N + plan.src[None, :],
                          N, 2, (plan.src, plan.dst), longest)
        # the world's held commands (actuate channel)
        self.held = np.zeros((B, N, 2))
        self.act = _Link(plan.actuate, (B, N), own, N, 1, (agents, world), longest)
        self.stalled: np.ndarray | None = None
        self.not_self = ~np.eye(N, dtype=bool)[None]
        self.any_beacons = not plan.sensor.all()

    def run(self, observer: Observer) -> dict[str, np.ndarray]:
        """Step every run to the end; returns the messages each channel lost, per run."""
        with np.errstate(over="ignore", invalid="ignore"):  # a run flying apart: see batch.py
            observer.state(0, self.z, self.v, self.dpair)
            for k in range(self.p.steps):
                if self.p.stalls.on:
                    self.stalled = self.p.stalls.step(k)
                self._sense(k)
                self._beacons(k)
                u, g, beta, on, amax = self._commands()
                self._world(k, u)
                observer.step(k, self.held, g, beta, on, amax)
                self.z, self.v = dynamics.step(self.z, self.v, self.held, self.p.dt)
                self.dpair = law.pair_distances(self.z, self.pi, self.pj)
                observer.state(k + 1, self.z, self.v, self.dpair)
        # A state that stops being finite never is again (NaN and infinities propagate
        # through every operation of a step, min and max included), so the last one says
        # which runs the reference would have stopped.
        self.finite = np.isfinite(self.z).all(axis=(1, 2)) & np.isfinite(self.v).all(axis=(1, 2))
        return {"sense": self.sense.lost, "peer": self.peer.lost, "actuate": self.act.lost}

    def _readings(self, k: int) -> tuple[np.ndarray, np.ndarray | None]:
        """What the range sensor reports at step k: (B, N, N) who is within range of whom and
        the measured positions ([b, i, j]: what i measures of j; None: z itself)."""
        p = self.p
        shape = (p.b, p.n, p.n)
        pos = np.broadcast_to(self.z[:, None, :, :], shape + (2,))
        if not p.sensor.any():
            return np.zeros(shape, dtype=bool), pos
        seen = law.sensed(self.dpair, p.range, self.square, p.range_uniform)
        if self.any_beacons:
            seen &= p.sensor[:, None, None]
        if p.noise_hash is None and p.sense.zero:
            return seen, None  # what is sensed is z itself, now
        if p.noise_hash is not None:  # agent.sensing.measured
            u1, u2 = uniforms(p.noise_hash, k)
            amp = p.noise
            noisy = np.stack((pos[..., 0] + amp * (2.0 * u1 - 1.0),
                              pos[..., 1] + amp * (2.0 * u2 - 1.0)), axis=-1)
            pos = np.where((amp > 0.0)[..., None], noisy, pos)
        return seen, pos

    def _sense(self, k: int) -> None:
        seen, pos = self._readings(k)
        if self.sense.pending is None:
            self.own_z, self.own_v, self.seen, self.seen_z = self.z, self.v, seen, pos
            return
        self.sense.deliver(k, self.stalled, self.z, self.v)
        self.sense.update(self.own_z, self.own_v)
        if self.ring_seen is None:  # no run senses: the readings are never looked at
            return
        hs, hp = self.ring_seen
        w = self.sense.ring
        hs[k % w] = seen
        hp[k % w] = self.z if self.exact_readings else pos
        b, i = np.nonzero(self.sense.newer[..., 0])
        slot = self.sense.stamp[b, i] % w
        self.seen[b, i] = hs[slot, b, i]
        self.seen_z[b, i] = hp[slot, b] if self.exact_readings else hp[slot, b, i]

    def _beacons(self, k: int) -> None:
        if self.peer.pending is None:
            self.heard_z = np.take(self.own_z, self.p.src, axis=1)
            self.heard_v = np.take(self.own_v, self.p.src, axis=1)
            return
        self.peer.deliver(k, self.stalled, self.own_z, self.own_v)
        self.peer.update(self.heard_z, self.heard_v)

    def _commands(self):
        p, g = self.p, self.p.graph
        gam = law.gamma(self.own_z, self.own_v, self.heard_z, self.heard_v, g, p.law)
        if self.any_beacons:
            seen_z = self.seen_z if self.seen_z is not None else \
                np.broadcast_to(self.z[:, None], (p.b, p.n, p.n, 2))
            others = law.dense(np.where(p.sensor[:, None, None, None], seen_z,
                                        np.take(self.heard_z, p.others, axis=1)))
            present = np.where(p.sensor[:, None, None], self.seen, self.not_self)
        else:  # sensor mode: only the few agents sensed are looked at
            present = self.seen
            others = law.shared(self.z) if self.seen_z is None else law.dense(self.seen_z)
        beta, on = law.repulsion(self.own_z, others, present, p.law)
        u, amax = law.bound_norm(gam + beta, p.law)
        return u, gam, beta, on, amax

    def _world(self, k: int, u: np.ndarray) -> None:
        if self.act.pending is None:
            self.held = u
            return
        self.act.deliver(k, self.stalled, u)
        self.held = self.held.copy()  # the observers keep the last step's
        self.act.update(self.held)
