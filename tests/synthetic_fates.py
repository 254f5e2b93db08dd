"""A realtime run's log as a known latency model would have made it: the COMMAND and STATE
messages whose fates the fit reads (world/fates.py), made from the model's own deliveries.

Each agent computes at every step it is not stalled at (a stalled agent sends nothing); its
command names the newest sense and beacons delivered to it by then; the world's state names
the newest command delivered to it. That is what a realtime run's log says, so the fit of
these messages must find the model again.
"""

from __future__ import annotations

import numpy as np

from agent.latency import LatencyModel
from agent.protocol import AgentState, CommandMsg, WorldState
from world.batch.fates import deliveries
from world.fates import MessageFates, fates_from_messages


def _held(due: np.ndarray, steps: int) -> np.ndarray:
    """(steps,): the newest send step delivered by each step (-1: none yet)."""
    newest = np.full(steps, -1, dtype=np.int64)
    k = np.arange(steps)
    ok = (due >= 0) & (due < steps)
    np.maximum.at(newest, due[ok], k[ok])
    return np.maximum.accumulate(newest)


def synthetic_fates(model: LatencyModel, ids: tuple[int, ...],
                    peer_links: list[tuple[int, int]], steps: int, dt: float) -> MessageFates:
    due = deliveries([model], ids, peer_links, steps, dt)
    sense = {a: _held(due["sense"][0, i], steps) for i, a in enumerate(ids)}
    heard = {link: _held(due["peer"][0, n], steps) for n, link in enumerate(peer_links)}
    held = {a: _held(due["actuate"][0, i], steps) for i, a in enumerate(ids)}
    u = (0.0, 0.0)
    messages = []
    for a in ids:
        sched = model.schedule(a, dt)
        mine = [(j, h) for (j, i), h in heard.items() if i == a]
        for k in range(steps):
            if sched.stalled(k):
                continue
            messages.append(CommandMsg(a, k, 0, u, u, u, False, (), int(sense[a][k]),
                                       tuple((j, int(h[k])) for j, h in mine if h[k] >= 0)))
    for k in range(steps):
        messages.append(WorldState(k, k * dt, tuple(AgentState(a, u, u, u, int(held[a][k]))
                                                    for a in ids)))
    return fates_from_messages(ids, steps, dt, messages, "synthetic", model.seed)
