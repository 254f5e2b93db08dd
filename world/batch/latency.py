"""The latency model (agent/latency.py) for every message of a step of B runs at once.

A message's fate is a hash (splitmix64) of (seed, channel, sender, receiver, send step): the
link part is hashed once per run and link in Python by ``agent.latency._link_hash`` itself,
the step part here on uint64 arrays, which wrap exactly as the reference's ``& _MASK`` does.
The delivery step is computed with the reference's own float operations
(``ceil((delay + jitter u1) / dt - 1e-9)``), so every fate is the reference's, bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agent.latency import _CHANNEL_CODE, _STEP_TOL, LatencyModel, _link_hash, _steps

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_LCG = np.uint64(0x5DEECE66D)
_S30, _S27, _S31, _S11 = (np.uint64(s) for s in (30, 27, 31, 11))
_UNIT = 2.0**-53
LOST = -1  # the due step of a lost message


def mix(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser on a uint64 array (``agent.latency._mix``)."""
    x = x + _GOLDEN  # a new array; the rest in place (uint64 wraps as the reference masks)
    x ^= x >> _S30
    x *= _M1
    x ^= x >> _S27
    x *= _M2
    x ^= x >> _S31
    return x


def uniforms(link_hash: np.ndarray, step: int | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``agent.latency.uniforms`` for the links whose hashes are given, at one send step (or
    at the steps of an array that broadcasts against them)."""
    h = mix(link_hash ^ np.asarray(step, dtype=np.uint64))
    h2 = mix(h ^ _LCG)
    return (h >> _S11).astype(np.float64) * _UNIT, (h2 >> _S11).astype(np.float64) * _UNIT


def link_hashes(seeds: Sequence[int], code: int, links: Sequence[tuple[int, int]]) -> np.ndarray:
    """(B, L) uint64: the hash of every run's (seed) link (src, dst) on channel ``code``."""
    return np.array([[_link_hash(s, code, a, b) for a, b in links] for s in seeds],
                    dtype=np.uint64)


class Channel:
    """One channel of B runs over L links: where each message of a step is delivered.

    ``models[b][l]`` is run b's LinkModel of link l; ``exists[b, l]`` says whether the link
    carries messages in run b (beacons go along the graph in sensor mode, to everyone in
    beacons mode); a link that does not exist never delivers and loses nothing.
    """

    def __init__(self, name: str, latencies: Sequence[LatencyModel],
                 links: Sequence[tuple[int, int]], exists: np.ndarray, dt: float) -> None:
        self.dt, self.exists = dt, exists
        models = [[lat.link(name, a, b) for a, b in links] for lat in latencies]
        self.delay = np.array([[m.delay for m in row] for row in models]).reshape(exists.shape)
        self.jitter = np.array([[m.jitter for m in row] for row in models]).reshape(exists.shape)
        self.loss = np.array([[m.loss for m in row] for row in models]).reshape(exists.shape)
        self.timed = np.array([[not m.is_zero for m in row] for row in models],
                              dtype=bool).reshape(exists.shape) & exists
        self.zero = not self.timed.any()  # every message delivered at its send step
        self.lossy = bool((self.loss[self.timed] > 0).any())
        self.hash = link_hashes([lat.seed for lat in latencies], _CHANNEL_CODE[name], links) \
            if not self.zero else None
        worst = [_steps(d + j, dt) for d, j in
                 zip(self.delay[self.timed].tolist(), self.jitter[self.timed].tolist(),
                     strict=True)]
        self.window = max(worst, default=0) + 1  # a message is due at most window - 1 later
        # fates are computed for this many steps at once (numpy's cost per call amortised)
        self.chunk = max(1, min(64, 2_000_000 // max(1, exists.size)))
        self.first = 0
        self.fates: tuple[np.ndarray, np.ndarray | None] = (np.zeros((0, *exists.shape)), None)

    def due(self, step: int) -> tuple[np.ndarray, np.ndarray | None]:
        """(B, L) int64: the step each message sent at ``step`` is delivered at (LOST: never,
        also for links that do not exist); and how many each run lost (None: none can be)."""
        if self.zero:
            return np.where(self.exists, step, LOST), None
        t = step - self.first
        if not 0 <= t < len(self.fates[0]):
            self.first, t = step, 0
            self.fates = self._fates(np.arange(step, step + self.chunk)[:, None, None])
        due, lost = self.fates
        return due[t], None if lost is None else lost[t]

    def _fates(self, step: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``due`` for the (T, 1, 1) send steps ``step``: (T, B, L) and (T, B)."""
        due = np.where(self.exists, step, LOST)
        u1, u2 = uniforms(self.hash, step)
        late = self.jitter * u1  # ceil((delay + jitter u1) / dt - 1e-9), in place
        late += self.delay  # (IEEE addition commutes: the same bits as delay + jitter u1)
        late /= self.dt
        late -= _STEP_TOL
        np.ceil(late, out=late)
        np.maximum(late, 0.0, out=late)
        due = np.where(self.timed, step + late.astype(np.int64), due)
        if not self.lossy:
            return due, None
        lost = self.timed & (u2 < self.loss)
        due[lost] = LOST
        return due, lost.sum(axis=-1)


class Pending:
    """What a receiver will have been delivered, per link: the newest send stamp due at each
    of the next ``window`` steps (a view keeps the newest by stamp, so the newest suffices)."""

    def __init__(self, window: int, shape: tuple[int, ...]) -> None:
        self.window = window
        size = int(np.prod(shape))
        # one more row where what is never delivered is put
        self.best = np.full((window + 1, *shape), LOST, dtype=np.int64)
        self.flat = self.best.reshape(-1)
        self.base = np.arange(size).reshape(shape)
        self.size = size

    def put(self, step: int, due: np.ndarray) -> None:
        """The messages sent at ``step`` with their due steps (LOST for none). Later sends
        are newer, so each simply overwrites what its slot held."""
        slot = np.where(due == LOST, self.window, due % self.window)
        self.flat[slot * self.size + self.base] = step

    def take(self, step: int) -> np.ndarray:
        """The newest stamp delivered at ``step`` per link (LOST: nothing), and forget it."""
        s = step % self.window
        got = self.best[s].copy()
        self.best[s] = LOST
        return got
