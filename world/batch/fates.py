"""Every message's delivery step under B latency models at once, as arrays: what the
reference's ``LatencyModel.delivery`` gives for each (channel, link, send step), computed by
the batched engine's own channels and stalls (a draw of a fitted model is checked with it,
tools/log/fit.py)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agent.latency import WORLD, LatencyModel
from world.batch.latency import LOST, Channel
from world.batch.stalls import Stalls


def deliveries(models: Sequence[LatencyModel], ids: tuple[int, ...],
               peer_links: list[tuple[int, int]], steps: int, dt: float
               ) -> dict[str, np.ndarray]:
    """channel -> (B, L, steps) int64: the step each message is delivered at (-1: lost), L
    the channel's links in the order (world -> each agent), ``peer_links``, (each agent ->
    world)."""
    b = len(models)
    links = {"sense": [(WORLD, a) for a in ids], "peer": list(peer_links),
             "actuate": [(a, WORLD) for a in ids]}
    pos = {a: k for k, a in enumerate(ids)}
    n = len(ids)
    ends = {"sense": (np.full(n, n), np.arange(n)),
            "peer": (np.array([pos[j] for j, _ in peer_links], dtype=np.int64),
                     np.array([pos[i] for _, i in peer_links], dtype=np.int64)),
            "actuate": (np.arange(n), np.full(n, n))}
    chans = {ch: Channel(ch, models, ls, np.ones((b, len(ls)), dtype=bool), dt)
             for ch, ls in links.items()}
    stalls = Stalls(models, ids, dt)
    out = {ch: np.full((b, len(ls), steps), LOST, dtype=np.int64) for ch, ls in links.items()}
    asleep = np.zeros((b, n + 1, steps + stalls.longest + 1), dtype=bool)
    for k in range(steps):
        stalled = stalls.step(k) if stalls.on else None
        if stalled is not None:
            asleep[:, :, k] = stalled
        for ch, c in chans.items():
            due = c.due(k) if len(links[ch]) else np.zeros((b, 0), dtype=np.int64)
            if stalled is not None:
                due = np.where(stalled[:, ends[ch][0]], LOST, due)
            out[ch][:, :, k] = due
    if stalls.on:  # a stalled receiver takes what is due at its wake-up
        for k in range(steps, asleep.shape[2]):
            asleep[:, :, k] = stalls.step(k)
        wake = _wake(asleep)
        for ch, arr in out.items():
            dst = ends[ch][1]
            ok = arr >= 0
            rows = np.broadcast_to(np.arange(b)[:, None, None], arr.shape)
            procs = np.broadcast_to(dst[None, :, None], arr.shape)
            capped = np.minimum(arr, wake.shape[2] - 1)
            arr[ok] = wake[rows[ok], procs[ok], capped[ok]]
    return out


def _wake(asleep: np.ndarray) -> np.ndarray:
    """(B, P, T): the first step at or after each step at which the process is awake."""
    b, p, t = asleep.shape
    out = np.empty((b, p, t), dtype=np.int64)
    nxt = np.full((b, p), t - 1, dtype=np.int64)
    for k in range(t - 1, -1, -1):
        nxt = np.where(asleep[:, :, k], nxt, k)
        out[:, :, k] = nxt
    return out
