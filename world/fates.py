"""The fates a distributed run's messages really had, read from its log, as a latency model
the reference simulator runs with (``formation simulate CONFIG --latency-from LOG``).

What an agent computes at a step depends only on the newest sense and beacons it has been
delivered by then, and what the world applies on the newest command delivered; the log holds
exactly that: every COMMAND says the stamp of the sense it used and, in a realtime run, the
step of every beacon it used (``heard``), and every STATE the stamp of the command the world
held (``held``; -2 for an agent that left). So:

- a sense (or beacon) of step s was delivered, as far as anything could tell, at the first
  step m at which a command of its receiver used it; one never used is lost (it was
  superseded, or it came too late to matter);
- a command of step s at the first step the world held it; a beacon or command of a step the
  sender skipped was never sent: lost.

``MessageFates`` answers ``delivery`` from that table: the simulator then gives the run's own
trajectory. ``SampledFates`` draws from the measured fates instead, per channel and link: the
lag in steps from their empirical distribution and the loss from their lost share, with the
latency model's hash and a seed, so several seeds show the spread a run under those
conditions can have.
"""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from agent.latency import CHANNELS, WORLD, uniforms
from agent.protocol import CommandMsg, WorldState

_CODES = {"sense": 11, "peer": 12, "actuate": 13}  # hash channels of their own


@dataclass
class MessageFates:
    """(channel, sender, receiver, send step) -> delivery step; absent: lost."""

    dt: float
    steps: int
    table: dict[tuple[str, int, int, int], int] = field(default_factory=dict)
    idle_from: dict[int, int] = field(default_factory=dict)  # agent index -> first idle step
    source: str = ""
    seed: int = 0  # what the range sensor's noise hashes with (the run's own seed)
    # agent id -> the steps it sent a command for (realtime agents skip steps they were too
    # late for: what the latency fit reads as stalls, world/latency_fit.py)
    computed: dict[int, set[int]] = field(default_factory=dict)

    is_zero = False
    # the run's own record: each step's terms are those of the command applied (a realtime
    # agent computed no command at the steps it skipped; world/step.py, AppliedTerms)
    records_applied = True

    def delivery(self, channel: str, src: int, dst: int, step: int, dt: float) -> int | None:
        return self.table.get((channel, src, dst, step))

    def min_delay_steps(self, channel: str, src: int, dst: int, dt: float) -> int:
        return 0

    def idle(self, step: int) -> tuple[int, ...]:
        return tuple(i for i, k in self.idle_from.items() if step >= k)

    def max_delay(self) -> float:
        lags = [due - k for (_, _, _, k), due in self.table.items()]
        return max(lags, default=0) * self.dt

    def lost(self, ids: tuple[int, ...], steps: int, dt: float,
             peer_links: list[tuple[int, int]] | None = None) -> dict[str, int]:
        links = {"sense": [(WORLD, a) for a in ids], "actuate": [(a, WORLD) for a in ids],
                 "peer": peer_links or [(a, b) for a in ids for b in ids if a != b]}
        return {ch: sum(1 for src, dst in links[ch] for k in range(steps)
                        if (ch, src, dst, k) not in self.table) for ch in CHANNELS}

    def to_dict(self) -> dict[str, Any]:
        return {"from_log": self.source, "mode": "exact", "messages": len(self.table)}

    def describe(self) -> str:
        return (f"the message fates of the recorded run {self.source}: delivered up to "
                f"{self.max_delay():g} s late, and some never")

    def lags(self) -> dict[tuple[str, int, int], Counter]:
        """Per link, how many messages had each lag in steps."""
        out: dict[tuple[str, int, int], Counter] = defaultdict(Counter)
        for (ch, src, dst, k), due in self.table.items():
            out[(ch, src, dst)][due - k] += 1
        return out


@dataclass
class SampledFates(MessageFates):
    """Fates drawn per message from the measured ones of the same link (see the module)."""

    cdf: dict[tuple[str, int, int], list[tuple[float, int]]] = field(default_factory=dict)
    loss: dict[tuple[str, int, int], float] = field(default_factory=dict)
    draw_seed: int = 0
    records_applied = False  # another run under those conditions: recorded as simulated

    def delivery(self, channel: str, src: int, dst: int, step: int, dt: float) -> int | None:
        link = (channel, src, dst)
        cdf = self.cdf.get(link)
        if not cdf:
            return None  # nothing of this link ever arrived
        u1, u2 = uniforms(self.draw_seed, _CODES[channel], src, dst, step)
        if u2 < self.loss.get(link, 0.0):
            return None
        for p, lag in cdf:
            if u1 < p:
                return step + lag
        return step + cdf[-1][1]

    def to_dict(self) -> dict[str, Any]:
        return {"from_log": self.source, "mode": "sampled", "seed": self.draw_seed}

    def max_delay(self) -> float:
        return max((cdf[-1][1] for cdf in self.cdf.values()), default=0) * self.dt

    def describe(self) -> str:
        return (f"message fates drawn (seed {self.draw_seed}) from those of the recorded run "
                f"{self.source}: up to {self.max_delay():g} s late, and some never")


def fates_from_messages(ids: Iterable[int], steps: int, dt: float,
                        messages: Iterable[CommandMsg | WorldState], source: str = "",
                        seed: int = 0) -> MessageFates:
    """The table of a run from its COMMAND and STATE messages (any order)."""
    ids = tuple(ids)
    index = {a: k for k, a in enumerate(ids)}
    f = MessageFates(dt, steps, source=source, seed=seed)
    first: dict[tuple[str, int, int, int], int] = {}

    def used(key: tuple[str, int, int, int], at: int) -> None:
        if key[3] >= 0 and (key not in first or at < first[key]):
            first[key] = at

    for msg in messages:
        if isinstance(msg, CommandMsg):
            f.computed.setdefault(msg.agent, set()).add(msg.step)
            used(("sense", WORLD, msg.agent, msg.sense_stamp), msg.step)
            for j, s in msg.heard:
                used(("peer", j, msg.agent, s), msg.step)
        elif isinstance(msg, WorldState) and msg.step < steps:
            for a in msg.agents:
                if a.held == -2:
                    i = index[a.id]
                    f.idle_from[i] = min(f.idle_from.get(i, steps), msg.step)
                else:
                    used(("actuate", a.id, WORLD, a.held), msg.step)
    f.table = first
    return f


def fates_from_log(log) -> MessageFates:
    """The fates of a recorded run (a tools.log.reader.Log)."""
    from agent import protocol

    def messages():
        with log.recovery.reading() as reading:
            for schema, _ch, m in reading.iter_messages():
                if schema is not None and schema.name in ("formation.Command",
                                                          "formation.WorldState"):
                    yield protocol.from_json(schema.name, json.loads(m.data))

    sc = log.scenario
    return fates_from_messages(sc.ids, sc.steps, sc.dt, messages(), str(log.path),
                               sc.latency.seed)


def sampled(fates: MessageFates, ids: tuple[int, ...], seed: int) -> SampledFates:
    """Fates drawn from ``fates``' per-link distributions (lags and losses), with ``seed``."""
    lags = fates.lags()
    out = SampledFates(fates.dt, fates.steps, source=fates.source, seed=fates.seed,
                       idle_from=dict(fates.idle_from), draw_seed=seed)
    for link, counts in lags.items():
        total = sum(counts.values())
        acc, cdf = 0, []
        for lag in sorted(counts):
            acc += counts[lag]
            cdf.append((acc / total, lag))
        out.cdf[link] = cdf
        out.loss[link] = 1.0 - total / max(fates.steps, 1)  # one message a step could be sent
    return out
