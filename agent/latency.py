"""The communication latency model, in simulation time, shared by every kind of run.

Three channels: ``sense`` (world -> agent i: its own state), ``peer`` (agent j -> agent i:
j's beacon) and ``actuate`` (agent i -> world: its command). A message sent at step k on a
link gets a delay ``delay + jitter * U1`` seconds and is lost when ``U2 < loss``, U1 and U2
uniform on [0, 1). It is delivered at the first step at or after its send time plus its
delay: step k + ceil(delay / dt) (computed with a tolerance of 1e-9 steps, so that 0.05 s at
dt = 0.01 s is 5 steps and not 6). A lost message is never delivered.

Delays come in bursts on a real stack, so the model has three correlated parts as well, each
off unless the scenario asks for it: process stalls (agent/stalls.py: a stalled sender sends
nothing, a stalled receiver takes what is due when it wakes), shared stalls (machine-wide
events that stall many processes at the same steps) and bursty links (agent/links.py: a
two-state Gilbert-Elliott process per link or per channel, with the channel's values in the
good state and its own in the bad one).

Nothing is drawn from a stateful generator: every draw is a hash (splitmix64) of the seed and
of what it is for (agent/fatehash.py). So whoever receives a message, the reference simulator
or a real agent process, computes the same fate for it, in any order, with no shared state.
docs/latency.md states the model with worked examples.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from agent.fatehash import CODES, STEP_TOL, link_hash, mix, steps, uniforms
from agent.links import EVERY_LINK, Bursts, Chain, LinkModel
from agent.stalls import Schedule, Stalls

CHANNELS = ("sense", "peer", "actuate")
WORLD = -1  # the world's id on the sense and actuate links
_CHANNEL_CODE = {ch: CODES[ch] for ch in CHANNELS}
SENSOR_CODE = CODES["sensor"]  # the range sensor's noise draws from the same hash
_STEP_TOL = STEP_TOL
_steps = steps
_link_hash = link_hash
_mix = mix

__all__ = ["CHANNELS", "WORLD", "Bursts", "LatencyModel", "LinkModel", "Stalls", "uniforms"]


@dataclass(frozen=True)
class LatencyModel:
    sense: LinkModel = LinkModel()
    peer: LinkModel = LinkModel()
    actuate: LinkModel = LinkModel()
    links: dict[tuple[int, int], LinkModel] = field(default_factory=dict)  # peer (from, to)
    seed: int = 0
    stalls: Stalls = Stalls()
    bursts: dict[str, Bursts] = field(default_factory=dict)  # channel -> its bursts
    # per-agent values of the sense and actuate links: ("sense", i) or ("actuate", i)
    ends: dict[tuple[str, int], LinkModel] = field(default_factory=dict)
    # a link's own bursts: (channel, src, dst); with scope "channel" only the bad values differ
    link_bursts: dict[tuple[str, int, int], Bursts] = field(default_factory=dict)
    # the stall schedules and burst chains computed so far, per dt (not part of the model)
    _memo: dict = field(default_factory=dict, compare=False, repr=False)

    @cached_property  # frozen: asked for every message, computed once
    def is_zero(self) -> bool:
        return (self.sense.is_zero and self.peer.is_zero and self.actuate.is_zero
                and all(m.is_zero for m in self.links.values())
                and all(m.is_zero for m in self.ends.values()) and not self.correlated)

    @cached_property  # frozen: asked for every message, computed once
    def correlated(self) -> bool:
        """Whether stalls or bursts are on: then a message's fate depends on more than its
        own link's values."""
        return not self.stalls.is_zero or bool(self.bursts)

    def link(self, channel: str, src: int, dst: int) -> LinkModel:
        """The link's values (in the good state, when its channel is bursty)."""
        if channel == "peer":
            return self.links.get((src, dst), self.peer)
        if channel == "sense":
            return self.ends.get(("sense", dst), self.sense)
        return self.ends.get(("actuate", src), self.actuate)

    def bursts_of(self, channel: str, src: int, dst: int) -> Bursts | None:
        """The link's bursts, or None when its channel has none."""
        if channel not in self.bursts:
            return None
        return self.link_bursts.get((channel, src, dst), self.bursts[channel])

    def min_delay_steps(self, channel: str, src: int, dst: int, dt: float) -> int:
        """No message on this link can arrive sooner than this many steps after it was sent."""
        delay = self.link(channel, src, dst).shortest()
        b = self.bursts_of(channel, src, dst)
        if b is not None:
            delay = min([delay, *(m.shortest() for m in b.links())])
        return _steps(delay, dt)

    def delivery(self, channel: str, src: int, dst: int, step: int, dt: float) -> int | None:
        """The step at which a message sent at ``step`` is delivered, or None if it is lost."""
        m = self.link(channel, src, dst)
        if not self.correlated:
            if m.is_zero:
                return step
            return _fate(m, self.seed, channel, src, dst, step, dt)
        if self.schedule(src, dt).stalled(step):
            return None  # a stalled process sends nothing
        b = self.bursts_of(channel, src, dst)
        if b is not None:
            m = b.values(self.chain(channel, src, dst, dt).state(step), m)
        due = step if m.is_zero else _fate(m, self.seed, channel, src, dst, step, dt)
        return None if due is None else self.schedule(dst, dt).wake(due)

    def schedule(self, process: int, dt: float) -> Schedule:
        """Which steps ``process`` (an agent's id, or WORLD) is stalled at."""
        key = ("stalls", process, dt)
        got = self._memo.get(key)
        if got is None:
            got = self._memo[key] = Schedule(self.stalls, self.seed, process, dt)
        return got

    def chain(self, channel: str, src: int, dst: int, dt: float) -> Chain:
        """The burst state of a link (or of its whole channel) at every step."""
        b = self.bursts[channel]
        if b.scope == "channel":
            src = dst = EVERY_LINK
        else:
            b = self.link_bursts.get((channel, src, dst), b)
        key = ("bursts", channel, src, dst, dt)
        got = self._memo.get(key)
        if got is None:
            got = self._memo[key] = Chain(b, self.seed, CODES[f"bursts:{channel}"], src, dst, dt)
        return got

    def _every_link(self) -> list[LinkModel]:
        """Every set of link values the model holds: channels, links, ends, burst states."""
        return [self.sense, self.peer, self.actuate, *self.links.values(),
                *self.ends.values(), *(m for b in self.bursts.values() for m in b.links()),
                *(m for b in self.link_bursts.values() for m in b.links())]

    def max_delay(self) -> float:
        return max(m.longest() for m in self._every_link())

    def describe(self) -> str:
        """What of the model is on, for the audit: only the parts that are."""
        every = self._every_link()
        parts = []
        if self.max_delay() > 0:
            parts.append(f"delays up to {self.max_delay():g} s")
        if any(m.loss > 0 for m in every):
            parts.append("loss")
        if not self.stalls.is_zero:
            parts.append("process stalls")
        if self.bursts:
            parts.append("bursts on " + ", ".join(sorted(self.bursts)))
        return "communication latency: " + ", ".join(parts or ["none"])

    def idle(self, step: int) -> tuple[int, ...]:
        """Indices of the agents the world gives zero input at ``step``: none in the model
        (a replayed realtime run has those that left; world/fates.py)."""
        return ()

    def lost(self, ids: tuple[int, ...], steps: int, dt: float,
             peer_links: list[tuple[int, int]] | None = None) -> dict[str, int]:
        return lost_counts(self, ids, steps, dt, peer_links)

    def can_lose(self, channel: str, src: int, dst: int) -> bool:
        """Whether any message of this link can be lost."""
        if self.link(channel, src, dst).loss > 0.0 or not self.stalls.of(src).is_zero:
            return True
        b = self.bursts_of(channel, src, dst)
        return (b is not None and any(m.loss > 0.0 for m in b.links())) or \
            self.stalls.shared.hits(src)

    def to_dict(self, explicit: bool = False) -> dict:
        """The model as a scenario's [latency] table says it: its resolved form, or with
        ``explicit`` every distribution written out as its table (the wire's form: each
        process then draws from the same numbers; agent/protocol/latency.py reads it)."""
        out: dict[str, Any] = {"seed": self.seed, **{ch: getattr(self, ch).to_dict(explicit)
                                                      for ch in CHANNELS}}
        for ch, b in sorted(self.bursts.items()):
            out[ch]["bursts"] = b.to_dict(explicit)
        out["links"] = [self._link_dict("peer", a, b, m, explicit)
                        for (a, b), m in sorted(self.links.items())]
        for (ch, a), m in sorted(self.ends.items()):
            src, dst = (WORLD, a) if ch == "sense" else (a, WORLD)
            out["links"].append(self._link_dict(ch, src, dst, m, explicit))
        for ch, a, b in sorted(self.link_bursts):
            if not any(x.get("bursts") is not None and _ends(x, ch) == (a, b)
                       for x in out["links"]):
                m = self.link(ch, a, b)
                out["links"].append(self._link_dict(ch, a, b, m, explicit))
        if not self.stalls.agents.is_zero or self.stalls.world is not None \
                or self.stalls.by_agent:
            out["stalls"] = self.stalls.to_dict(explicit)
        if not self.stalls.shared.is_zero:
            out["shared_stalls"] = self.stalls.shared.to_dict(explicit)
        return out

    def _link_dict(self, channel: str, src: int, dst: int, m: LinkModel,
                   explicit: bool) -> dict:
        end: dict[str, Any] = {"from": src, "to": dst} if channel == "peer" else \
            {"channel": channel, **({"to": dst} if channel == "sense" else {"from": src})}
        out = {**end, **m.to_dict(explicit)}
        b = self.link_bursts.get((channel, src, dst))
        if b is not None:
            out["bursts"] = b.to_dict(explicit)
        return out


def _ends(link: dict, channel: str) -> tuple[int, int] | None:
    """(src, dst) of a link of ``to_dict``'s list, if it is one of ``channel``."""
    if link.get("channel", "peer") != channel:
        return None
    return link.get("from", WORLD), link.get("to", WORLD)


def _fate(m: LinkModel, seed: int, channel: str, src: int, dst: int, step: int,
          dt: float) -> int | None:
    u1, u2 = uniforms(seed, _CHANNEL_CODE[channel], src, dst, step)
    if u2 < m.loss:
        return None
    return step + _steps(m.seconds(u1), dt)


def lost_counts(model: LatencyModel, ids: tuple[int, ...], steps: int, dt: float,
                peer_links: list[tuple[int, int]] | None = None) -> dict[str, int]:
    """How many messages of each channel a run of ``steps`` steps loses: the model is a pure
    function, so anyone can count them after the fact. ``peer_links`` are the (sender,
    receiver) pairs beacons travel on (every ordered pair when not given)."""
    out = {ch: 0 for ch in CHANNELS}
    if model.is_zero:
        return out
    links = {
        "sense": [(WORLD, a) for a in ids],
        "peer": peer_links if peer_links is not None else
        [(a, b) for a in ids for b in ids if a != b],
        "actuate": [(a, WORLD) for a in ids],
    }
    for ch, pairs in links.items():
        for src, dst in pairs:
            if not model.can_lose(ch, src, dst):
                continue
            out[ch] += sum(model.delivery(ch, src, dst, k, dt) is None for k in range(steps))
    return out


def vars_(m: LinkModel) -> dict:
    return m.to_dict()
