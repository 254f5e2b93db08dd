"""What one link of a channel does to a message: its delay, jitter and loss, and, when the
channel is bursty, the two-state (Gilbert-Elliott) process that switches it between its good
values and its bad ones.

The state of a bursty link at each step is a Markov chain driven by the run's hash
(agent/fatehash.py), computed forward on demand: a receiver that needs it computes it alone,
as it computes a message's fate, and every process gets the same states.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

from agent.fatehash import uniforms
from agent.tables import Table

SCOPES = ("link", "channel")
EVERY_LINK = -4  # the sender and receiver hashed for a channel-wide chain


@dataclass(frozen=True)
class LinkModel:
    """A message is lost when U2 < ``loss``; otherwise its delay is ``delay + jitter U1``
    seconds or, when the link has an empirical table of ``delays`` (then delay = jitter = 0),
    the table's draw with U1."""

    delay: float = 0.0  # [s]
    jitter: float = 0.0  # [s], uniform extra delay on [0, jitter)
    loss: float = 0.0  # probability in [0, 1)
    delays: Table | None = None  # [s], an empirical distribution instead of delay + jitter

    @cached_property  # frozen: asked for every message, computed once
    def is_zero(self) -> bool:
        return (self.delay == 0.0 and self.jitter == 0.0 and self.loss == 0.0
                and self.delays is None)

    def seconds(self, u1: float) -> float:
        """The delay of a message that is not lost, from its first uniform."""
        if self.delays is not None:
            return self.delays.draw(u1)
        return self.delay + self.jitter * u1

    def shortest(self) -> float:
        return min(self.delays.values) if self.delays is not None else self.delay

    def longest(self) -> float:
        return max(self.delays.values) if self.delays is not None else self.delay + self.jitter

    def to_dict(self, explicit: bool = False) -> dict:
        out = {"delay": self.delay, "jitter": self.jitter, "loss": self.loss}
        if self.delays is not None:
            out["delays"] = self.delays.to_dict(explicit)
        return out


@dataclass(frozen=True)
class BurstState:
    """One state of a bursty link: how long it lasts on average, the link's values in it
    (None: the link's own values, as in a Gilbert-Elliott good state), and where the link
    goes when it leaves it (a table of state numbers with their weights)."""

    mean: float  # [s], at least dt: the state is left at a step with probability dt / mean
    link: LinkModel | None
    next: Table

    def to_dict(self, states: int = 2, explicit: bool = False) -> dict:
        out: dict = {"mean": self.mean, "next": _weights(self.next, states)}
        if self.link is not None:
            out.update(self.link.to_dict(explicit))
        return out


@dataclass(frozen=True)
class Bursts:
    """A channel's bursts: a Markov chain over ``states`` per link (or, with ``scope =
    "channel"``, one for all its links together). Two states with ``link=None`` first are a
    Gilbert-Elliott process: the channel's own values in the good state, others in the bad."""

    states: tuple[BurstState, ...]
    scope: str = "link"

    @classmethod
    def gilbert_elliott(cls, mean_good: float, mean_bad: float, bad: LinkModel,
                        scope: str = "link") -> Bursts:
        return cls((BurstState(mean_good, None, Table((1.0,), (1.0,))),
                    BurstState(mean_bad, bad, Table((0.0,), (1.0,)))), scope)

    def values(self, state: int, own: LinkModel) -> LinkModel:
        return self.states[state].link or own

    def links(self) -> list[LinkModel]:
        return [s.link for s in self.states if s.link is not None]

    def to_dict(self, explicit: bool = False) -> dict:
        return {"scope": self.scope,
                "states": [s.to_dict(len(self.states), explicit) for s in self.states]}


def _weights(t: Table, states: int) -> list[float]:
    """A state's ``next`` as one weight per state number."""
    out = [0.0] * states
    for v, w in zip(t.values, t.weights, strict=True):
        out[int(v)] += w
    return out


class Chain:
    """The state of one bursty link (or channel) at every step: state 0 at step 0; at step
    k > 0, in state s, the chain leaves s when u1 < dt / mean_s and goes to the state drawn
    from s's ``next`` table with u2, (u1, u2) = uniforms(seed, code, src, dst, k)."""

    def __init__(self, bursts: Bursts, seed: int, code: int, src: int, dst: int,
                 dt: float) -> None:
        self.leave = [dt / s.mean for s in bursts.states]
        self.next = [s.next for s in bursts.states]
        self.key = (seed, code, src, dst)
        self.states = bytearray(1)

    def state(self, step: int) -> int:
        states = self.states
        while len(states) <= step:
            k = len(states)
            s = states[-1]
            u1, u2 = uniforms(*self.key, k)
            states.append(int(self.next[s].draw(u2)) if u1 < self.leave[s] else s)
        return states[step]
