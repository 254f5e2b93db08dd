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

from agent.fatehash import CODES
from agent.latency import _CHANNEL_CODE, _STEP_TOL, LatencyModel, _link_hash, _steps
from agent.links import EVERY_LINK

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


class _Tables:
    """Distinct tables (agent/tables.py) and their draws for the rows that use each."""

    def __init__(self) -> None:
        self.items: list = []
        self.ids: dict[int, int] = {}

    def add(self, table) -> int:
        """The number of ``table`` (-1 for None)."""
        if table is None:
            return -1
        if id(table) not in self.ids:
            self.ids[id(table)] = len(self.items)
            self.items.append((table, np.array(table.cum), np.array(table.values),
                               float(table.total)))
        return self.ids[id(table)]

    def draw(self, which: np.ndarray, u: np.ndarray, out: np.ndarray) -> None:
        """``out[m] = table.draw(u[m])`` where ``which == table``'s number (Table.draw's rule:
        the first cumulative weight above u times the total, else the last value)."""
        for t, (_, cum, values, total) in enumerate(self.items):
            m = which == t
            if m.any():
                i = np.searchsorted(cum, u[m] * total, side="right")
                out[m] = values[np.minimum(i, len(values) - 1)]


class Channel:
    """One channel of B runs over L links: where each message of a step is delivered.

    ``exists[b, l]`` says whether link l carries messages in run b (beacons go along the graph
    in sensor mode, to everyone in beacons mode); a link that does not exist never delivers.
    Each link's values may change with the state of its bursts' chain (agent/links.py), which
    is stepped here with the reference's rule; a process's stalls are the engine's
    (world/batch/stalls.py).
    """

    def __init__(self, name: str, latencies: Sequence[LatencyModel],
                 links: Sequence[tuple[int, int]], exists: np.ndarray, dt: float) -> None:
        self.dt, self.exists = dt, exists
        shape = exists.shape
        bursts = [[lat.bursts_of(name, a, b) for a, b in links] for lat in latencies]
        k = max((len(x.states) for row in bursts for x in row if x is not None), default=1)
        self.tables = _Tables()
        values = np.zeros((4, k, *shape))  # delay, jitter, loss, table number, per state
        timed = np.zeros((k, *shape), dtype=bool)
        leave = np.zeros((k, *shape))  # per step, in each state; 0: a link without bursts
        nxt = np.full((k, *shape), -1, dtype=np.int64)
        worst = 0
        for r, lat in enumerate(latencies):
            for c, (a, b) in enumerate(links):
                own, bu = lat.link(name, a, b), bursts[r][c]
                for s in range(k):
                    m = own if bu is None else bu.values(min(s, len(bu.states) - 1), own)
                    values[:, s, r, c] = (m.delay, m.jitter, m.loss, self.tables.add(m.delays))
                    timed[s, r, c] = not m.is_zero and exists[r, c]
                    if exists[r, c]:
                        worst = max(worst, _steps(m.longest(), dt))
                    if bu is not None and s < len(bu.states):
                        leave[s, r, c] = dt / bu.states[s].mean
                        nxt[s, r, c] = self.tables.add(bu.states[s].next)
        self.delay, self.jitter, self.loss = values[0], values[1], values[2]
        self.table = values[3].astype(np.int64)
        self.timed, self.leave, self.next = timed, leave, nxt
        self.bursty = bool((leave > 0).any())
        self.lossy = bool((values[2] > 0).any())
        self.correlated = any(lat.correlated for lat in latencies)
        self.zero = not timed.any() and not self.correlated  # every message at its send step
        # every message due at its send step, but processes stall: only the stalls decide
        self.at_once = not timed.any() and not self.bursty
        seeds = [lat.seed for lat in latencies]
        self.hash = None if self.zero else link_hashes(seeds, _CHANNEL_CODE[name], links)
        if self.bursty:  # a channel-wide chain hashes (-4, -4) for every link: one chain
            self.chain_hash = np.array(
                [[_link_hash(lat.seed, CODES[f"bursts:{name}"],
                             *((EVERY_LINK, EVERY_LINK) if bu is not None and bu.scope ==
                               "channel" else (a, b)))
                  for (a, b), bu in zip(links, row, strict=True)]
                 for lat, row in zip(latencies, bursts, strict=True)], dtype=np.uint64)
        self.state = np.zeros(shape, dtype=np.int64)
        self.window = worst + 1  # a message is due at most window - 1 steps after it is sent
        # fates are computed for this many steps at once (numpy's cost per call amortised)
        self.chunk = max(1, min(64, 2_000_000 // max(1, exists.size)))
        self.first = 0
        self.fates = np.zeros((0, *shape), dtype=np.int64)

    def due(self, step: int) -> np.ndarray:
        """(B, L) int64: the step each message sent at ``step`` is delivered at (LOST: never,
        also for links that do not exist), before the processes' stalls."""
        if self.at_once:  # (what _fates gives when no link is timed and none bursts)
            return np.where(self.exists, step, LOST)
        t = step - self.first
        if not 0 <= t < len(self.fates):
            self.first, t = step, 0
            self.fates = self._fates(step, self.chunk)
        return self.fates[t]

    def _states(self, first: int, count: int) -> np.ndarray:
        """(T, B, L): every link's chain state at the steps first .. first + count - 1
        (agent.links.Chain: state 0 at step 0; leave when u1 < dt / mean, go where u2 draws)."""
        out = np.zeros((count, *self.exists.shape), dtype=np.int64)
        if not self.bursty:
            return out
        s = self.state
        for t in range(count):
            k = first + t
            if k > 0:
                u1, u2 = uniforms(self.chain_hash, k)
                go = u1 < np.take_along_axis(self.leave, s[None], 0)[0]
                if go.any():
                    which = np.where(go, np.take_along_axis(self.next, s[None], 0)[0], -1)
                    drawn = np.zeros(s.shape)
                    self.tables.draw(which, u2, drawn)
                    s = np.where(go, drawn.astype(np.int64), s)
            out[t] = s
        self.state = s
        return out

    def _fates(self, first: int, count: int) -> np.ndarray:
        """``due`` for the send steps first .. first + count - 1: (T, B, L)."""
        step = np.arange(first, first + count)[:, None, None]
        st = self._states(first, count)[None]

        def at(a: np.ndarray) -> np.ndarray:
            return np.take_along_axis(np.broadcast_to(a[:, None], (a.shape[0], *st.shape[1:])),
                                      st, 0)[0]

        timed, delay, jitter, loss, table = (at(x) for x in (self.timed, self.delay,
                                                             self.jitter, self.loss, self.table))
        u1, u2 = uniforms(self.hash, step)
        late = jitter * u1  # ceil((delay + jitter u1) / dt - 1e-9), in place
        late += delay  # (IEEE addition commutes: the same bits as delay + jitter u1)
        if (table >= 0).any():  # an empirical table's draw instead (LinkModel.seconds)
            self.tables.draw(table, u1, late)
        late /= self.dt
        late -= _STEP_TOL
        np.ceil(late, out=late)
        np.maximum(late, 0.0, out=late)
        due = np.where(self.exists, step, LOST)
        due = np.where(timed, step + late.astype(np.int64), due)
        due[timed & (u2 < loss)] = LOST
        return due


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
