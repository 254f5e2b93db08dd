"""What one link of a channel does to a message: its delay, jitter and loss, and, when the
channel is bursty, the two-state (Gilbert-Elliott) process that switches it between its good
values and its bad ones.

The state of a bursty link at each step is a Markov chain driven by the run's hash
(agent/fatehash.py), computed forward on demand: a receiver that needs it computes it alone,
as it computes a message's fate, and every process gets the same states.
"""

from __future__ import annotations

from dataclasses import dataclass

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

    @property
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

    def to_dict(self) -> dict:
        out = {"delay": self.delay, "jitter": self.jitter, "loss": self.loss}
        if self.delays is not None:
            out["delays"] = self.delays.to_dict()
        return out


@dataclass(frozen=True)
class Bursts:
    """A channel's Gilbert-Elliott process: its links (or, with ``scope = "channel"``, all of
    them together) spend on average ``mean_good`` seconds in the good state, where the
    channel's own values apply, and ``mean_bad`` seconds in the bad state, where ``bad``
    applies."""

    mean_good: float  # [s], at least dt
    mean_bad: float  # [s], at least dt
    bad: LinkModel
    scope: str = "link"

    def probabilities(self, dt: float) -> tuple[float, float, float]:
        """(good -> bad, bad -> good) per step, and the stationary share of the bad state."""
        enter, leave = dt / self.mean_good, dt / self.mean_bad
        return enter, leave, enter / (enter + leave)

    def to_dict(self) -> dict:
        return {"scope": self.scope, "mean_good": self.mean_good, "mean_bad": self.mean_bad,
                **self.bad.to_dict()}


class Chain:
    """The state (bad or not) of one bursty link, or channel, at every step. Step 0 is bad
    with the stationary probability; then, from good, it turns bad when u < enter, and from
    bad it turns good when u < leave, u being the first uniform of (seed, code, src, dst, k)."""

    def __init__(self, bursts: Bursts, seed: int, code: int, src: int, dst: int,
                 dt: float) -> None:
        self.enter, self.leave, self.stationary = bursts.probabilities(dt)
        self.key = (seed, code, src, dst)
        self.states = bytearray()

    def bad(self, step: int) -> bool:
        states = self.states
        while len(states) <= step:
            k = len(states)
            u = uniforms(*self.key, k)[0]
            if k == 0:
                states.append(u < self.stationary)
            elif states[k - 1]:
                states.append(not u < self.leave)
            else:
                states.append(u < self.enter)
        return bool(states[step])
