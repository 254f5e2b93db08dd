"""The latency model fitted to a realtime run's own message fates (``formation latency fit``).

A realtime run's log says, for every message, when it was first used (world/fates.py) and
which steps each agent computed a command for. The fit reads the run as the model's parts:

1. **Stalls**: a step an agent did not compute for is a step it was stalled at (it woke to a
   newer sense). A step at which more agents were stalled together than independent stalls
   would make (the Poisson-binomial tail of the agents' own stall shares is under a tenth of
   what was seen) belongs to a *shared* stall; a run of such steps is one event, its length
   the run's, its share the fraction of agents it stalled. The other runs of stalled steps are
   each agent's own stalls: a rate per agent and one table of lengths for all.
2. **The actuate channel**: a command that reached the world after its step (first held
   later, or never: superseded) was late. Lateness comes in channel-wide spells (the world or
   the machine slow for a while), so it is fitted as the channel's Gilbert-Elliott process
   (scope "channel") by maximum likelihood (Baum-Welch): each agent's lateness probability in
   the good and in the bad state, the mean time in each state. A late command is delayed by
   the lags seen (1, 2, ... steps, their shares pooled over agents).
3. **The peer channel**: per link, the shares of the lags at which beacons were first used
   (a beacon never used counts as one step late: it was overtaken by the next), as the
   link's empirical delay table.
4. **The sense channel**: a sense an agent did not use at its own step is explained by the
   agent's stall, so the channel itself delivers at once.

Steps at which the sender or the receiver was stalled are left out of 2 and 3: the stalls
already make those messages stale. ``burst_stats`` measures the same statistics on any
fates, the run's own or a draw of the fitted model, so the fit can be checked against the
run it came from.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from agent.latency import WORLD, LatencyModel
from agent.links import Bursts, BurstState, LinkModel
from agent.stalls import SharedStalls, StallModel, Stalls
from agent.tables import Table

MAX_LAG = 8  # lateness beyond this many steps is counted as this many
_BW_ITERATIONS = 200  # at most: it stops when the likelihood no longer grows
_TINY = 1e-9


@dataclass
class Fit:
    model: LatencyModel
    notes: dict = field(default_factory=dict)  # what was estimated, for the report


def skipped(fates, ids: tuple[int, ...], steps: int) -> np.ndarray:
    """(N, steps) bool: the steps each agent computed no command for."""
    out = np.ones((len(ids), steps), dtype=bool)
    for i, a in enumerate(ids):
        done = [k for k in fates.computed.get(a, ()) if 0 <= k < steps]
        out[i, done] = False
    for i, k in fates.idle_from.items():  # an agent that left is not stalled: it is gone
        out[i, k:] = False
    return out


def fit(fates, ids: tuple[int, ...], steps: int, dt: float,
        peer_links: list[tuple[int, int]], seed: int = 0, states: int = 3) -> Fit:
    """The latency model whose draws look like ``fates`` (see the module)."""
    stalled = skipped(fates, ids, steps)
    shared_steps, shared, notes = _shared(stalled, dt)
    own, lengths = _own(stalled & ~shared_steps, ids, dt)
    notes.update(lengths)
    quiet = ~stalled  # the steps at which each agent ran
    actuate, act_notes = _actuate(fates, ids, steps, dt, quiet, states)
    notes["actuate"] = act_notes
    links, peer_notes = _peer(fates, ids, steps, dt, quiet, peer_links)
    notes["peer"] = peer_notes
    stalls = Stalls(agents=StallModel(), world=StallModel(), by_agent=own, shared=shared)
    model = LatencyModel(seed=seed, stalls=stalls, links=links, **actuate)
    return Fit(model, notes)


# --- stalls --------------------------------------------------------------------------------


def runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of every run of True in a 1-d bool array."""
    x = np.concatenate(([False], flags.astype(bool), [False]))
    edges = np.flatnonzero(x[1:] != x[:-1])
    return [(int(a), int(b - a)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _tail(q: np.ndarray) -> np.ndarray:
    """P(at least m of independent events with probabilities q happen), m = 0..len(q)."""
    dist = np.zeros(len(q) + 1)
    dist[0] = 1.0
    for p in q:
        dist[1:] = dist[1:] * (1 - p) + dist[:-1] * p
        dist[0] *= 1 - p
    return np.cumsum(dist[::-1])[::-1]


def _shared(stalled: np.ndarray, dt: float) -> tuple[np.ndarray, SharedStalls, dict]:
    n, steps = stalled.shape
    together = stalled.sum(axis=0)
    tail = _tail(stalled.mean(axis=1)) * steps  # steps expected with at least m stalled
    seen = np.array([(together >= m).sum() for m in range(n + 1)])
    floor = next((m for m in range(2, n + 1) if seen[m] > 0 and tail[m] <= 0.1 * seen[m]),
                 None)
    if floor is None:
        return np.zeros_like(stalled), SharedStalls(), {"shared_floor": None}
    events = runs(together >= floor)
    mask = np.zeros_like(stalled)
    hit, lengths = [], Counter()
    for start, length in events:
        mask[:, start:start + length] = stalled[:, start:start + length]
        hit.append(stalled[:, start:start + length].any(axis=1).mean())
        lengths[length] += 1
    shared = SharedStalls(rate=len(events) / (steps * dt), lengths=_table(lengths, dt),
                          share=float(np.mean(hit)), world=False)
    return mask, shared, {"shared_floor": int(floor), "shared_events": len(events)}


def _own(stalled: np.ndarray, ids: tuple[int, ...], dt: float
         ) -> tuple[dict[int, StallModel], dict]:
    steps = stalled.shape[1]
    lengths: Counter = Counter()
    counts = []
    for row in stalled:
        rs = runs(row)
        counts.append(len(rs))
        lengths.update(length for _, length in rs)
    if not lengths:
        return {}, {"own_stalls": 0}
    table = _table(lengths, dt)
    own = {a: StallModel(rate=c / (steps * dt), lengths=table)
           for a, c in zip(ids, counts, strict=True) if c}
    return own, {"own_stalls": sum(counts)}


def _table(counts: Counter, dt: float) -> Table:
    """Lengths in steps with their counts, as a table of seconds."""
    keys = sorted(counts)
    return Table(tuple(k * dt for k in keys), tuple(float(counts[k]) for k in keys))


# --- the actuate channel: one Gilbert-Elliott chain for all of it --------------------------


def lags(fates, channel: str, src: int, dst: int, steps: int, dt: float) -> np.ndarray:
    """(steps,) int: each message's lag until delivered (first used, for a run's own fates),
    -1 for a message never delivered."""
    table = getattr(fates, "table", None)
    if isinstance(table, dict):  # a recorded run's fates: read its table once
        by_link = _by_link(fates, steps)
        return by_link.get((channel, src, dst), np.full(steps, -1, dtype=np.int64))
    out = np.full(steps, -1, dtype=np.int64)
    for k in range(steps):
        due = fates.delivery(channel, src, dst, k, dt)
        if due is not None:
            out[k] = due - k
    return out


def _by_link(fates, steps: int) -> dict[tuple[str, int, int], np.ndarray]:
    memo = getattr(fates, "_lags", None)
    if memo is None or memo[0] != steps:
        out: dict[tuple[str, int, int], np.ndarray] = {}
        for (ch, src, dst, k), due in fates.table.items():
            if 0 <= k < steps:
                row = out.get((ch, src, dst))
                if row is None:
                    row = out[(ch, src, dst)] = np.full(steps, -1, dtype=np.int64)
                row[k] = due - k
        memo = (steps, out)
        fates._lags = memo
    return memo[1]


def _actuate(fates, ids, steps, dt, quiet, states: int) -> tuple[dict, dict]:
    lag = np.array([lags(fates, "actuate", a, WORLD, steps, dt) for a in ids])  # (N, T)
    late = (lag != 0) & quiet
    held = Counter(min(int(x), MAX_LAG) for x in lag[quiet & (lag > 0)].tolist())
    if not late.any():
        return {}, {"late_share": 0.0}
    shares = _shares(held)
    a, p, loglik = baum_welch(late.T, quiet.T, states)
    ends = {("actuate", x): LinkModel(delays=_late_table(float(p[0, i]), shares, dt))
            for i, x in enumerate(ids)}
    notes = {"late_share": float(late.sum() / max(quiet.sum(), 1)), "states": states,
             "loglik": loglik, "late": p.round(4).tolist(),
             "mean_steps": (1.0 / np.maximum(1.0 - np.diag(a), 1.0 / steps)).round(2).tolist()}
    if states < 2:
        return {"ends": ends}, notes
    means = [dt / max(1.0 - float(a[s, s]), 1.0 / steps) for s in range(states)]
    nexts = [Table(tuple(float(t) for t in range(states) if t != s),
                   tuple(max(float(a[s, t]), _TINY) for t in range(states) if t != s))
             for s in range(states)]

    def bursts(i: int | None) -> Bursts:
        rates = p.mean(axis=1) if i is None else p[:, i]
        return Bursts(tuple(BurstState(means[s], None if s == 0 else
                                       LinkModel(delays=_late_table(float(rates[s]), shares, dt)),
                                       nexts[s]) for s in range(states)), scope="channel")

    link_bursts = {("actuate", x, WORLD): bursts(i) for i, x in enumerate(ids)}
    return {"ends": ends, "bursts": {"actuate": bursts(None)}, "link_bursts": link_bursts}, notes


def _shares(held: Counter) -> dict[int, float]:
    """How late a late message is: the shares of lags 1, 2, ... among those seen."""
    total = sum(held.values())
    return {k: held[k] / total for k in sorted(held)} if total else {1: 1.0}


def _late_table(p: float, shares: dict[int, float], dt: float) -> Table:
    values = [0.0] + [k * dt for k in shares]
    weights = [1.0 - p] + [p * w for w in shares.values()]
    return Table(tuple(values), tuple(weights))


def baum_welch(x: np.ndarray, observed: np.ndarray, states: int,
               iterations: int = _BW_ITERATIONS) -> tuple[np.ndarray, np.ndarray, float]:
    """A hidden Markov chain over ``states`` states with independent Bernoulli emissions per
    column, fitted by maximum likelihood (Baum-Welch).

    ``x`` (T, N) bool, ``observed`` (T, N) bool (False: that column says nothing at that
    step). Returns the per-step transition matrix a (K, K), p (K, N) with p[s, i] the
    probability that column i is True in state s, the states sorted by their mean p (state 0
    the least), and the log-likelihood."""
    xf, mf = x.astype(float), observed.astype(float)
    rate = (xf * mf).sum(axis=0) / np.maximum(mf.sum(axis=0), 1)
    k = max(1, states)
    p = np.array([np.clip(rate * f, 0.0, 0.99) for f in np.linspace(0.3, 3.0, k)])
    a = np.full((k, k), 0.05 / max(k - 1, 1))
    np.fill_diagonal(a, 0.95 if k > 1 else 1.0)
    start = np.full(k, 1.0 / k)
    loglik = -math.inf
    for _ in range(iterations if k > 1 else 1):
        before = loglik
        q = np.clip(p, _TINY, 1 - _TINY)
        loge = xf @ np.log(q).T + ((1 - xf) * mf) @ np.log(1 - q).T  # (T, K)
        top = loge.max(axis=1, keepdims=True)
        e = np.exp(loge - top)
        alpha, beta, scale = _forward_backward(e, a, start)
        loglik = float(np.log(scale).sum() + top.sum())
        gamma = alpha * beta
        gamma /= gamma.sum(axis=1, keepdims=True)
        xi = (alpha[:-1, :, None] * a[None] * (e[1:] * beta[1:])[:, None, :]
              / scale[1:, None, None]).sum(axis=0)
        a = xi / np.maximum(xi.sum(axis=1, keepdims=True), _TINY)
        start = gamma[0]
        p = (gamma.T @ (xf * mf)) / np.maximum(gamma.T @ mf, _TINY)
        if loglik - before < 1e-6 * abs(loglik):
            break
    order = np.argsort(p.mean(axis=1), kind="stable")
    return a[order][:, order], p[order], loglik


def _forward_backward(e: np.ndarray, a: np.ndarray, start: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scaled forward and backward passes (alpha, beta and the scale of each step)."""
    t_len, k = e.shape
    alpha, beta, scale = np.empty((t_len, k)), np.empty((t_len, k)), np.empty(t_len)
    f = start * e[0]
    for t in range(t_len):
        if t:
            f = (f @ a) * e[t]
        c = f.sum() or _TINY
        f = f / c
        alpha[t], scale[t] = f, c
    b = np.ones(k)
    beta[-1] = b
    for t in range(t_len - 2, -1, -1):
        b = (a @ (e[t + 1] * b)) / scale[t + 1]
        beta[t] = b
    return alpha, beta, scale


# --- the peer channel: each link's own lags --------------------------------------------------


def _peer(fates, ids, steps, dt, quiet, peer_links) -> tuple[dict, dict]:
    index = {a: i for i, a in enumerate(ids)}
    links = {}
    lag0 = []
    for j, i in peer_links:
        lag = lags(fates, "peer", j, i, steps, dt)
        ok = quiet[index[j]] & quiet[index[i]]
        counts = Counter(min(max(int(x), 1) if x < 0 else int(x), MAX_LAG)
                         for x in lag[ok].tolist())
        if not counts:
            continue
        keys = sorted(counts)
        links[(j, i)] = LinkModel(delays=Table(tuple(k * dt for k in keys),
                                               tuple(float(counts[k]) for k in keys)))
        lag0.append(counts.get(0, 0) / sum(counts.values()))
    return links, {"lag0_share": [round(x, 3) for x in lag0]}


# --- what the fit is checked by --------------------------------------------------------------


def burst_stats(fates, ids: tuple[int, ...], steps: int, dt: float, channel: str) -> dict:
    """A channel's stale share (messages not used at their own step), its longest stale run
    on one link, and the share of steps at which at least half of the agents were stale."""
    links = [(a, WORLD) for a in ids] if channel == "actuate" else [(WORLD, a) for a in ids]
    stale = np.array([lags(fates, channel, s, d, steps, dt) != 0 for s, d in links])
    longest = max((length for row in stale for _, length in runs(row)), default=0)
    return {"stale": float(stale.mean()), "longest": int(longest),
            "half": float((stale.sum(axis=0) * 2 >= len(links)).mean())}
