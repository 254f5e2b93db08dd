"""Process stalls: steps at which a process (an agent, or the world) neither sends nor takes
in messages, as a process starved of CPU does.

Each process has stalls of its own, starting at any step with probability ``rate * dt`` and
lasting a number of steps drawn from a length distribution, and shared stalls, machine-wide
events that stall each process with probability ``share``. Which steps a process is stalled at
is a pure function of the run's hash (agent/fatehash.py), computed forward on demand, so any
receiver can tell, alone, whether the sender of a message was stalled when it sent it and
when the receiver itself wakes. docs/latency.md states the rule to the bit.
"""

from __future__ import annotations

from array import array
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from agent.fatehash import CODES, steps, uniforms
from agent.tables import Table

OWN = -2  # the receiver hashed for a process's own stalls
EVERY = -3  # the sender and receiver hashed for the machine-wide events


@dataclass(frozen=True)
class StallModel:
    rate: float = 0.0  # [1/s] stalls starting per second of sim time
    lengths: Table = Table()

    @cached_property  # frozen: asked for every message, computed once
    def is_zero(self) -> bool:
        return self.rate == 0.0

    def to_dict(self, explicit: bool = False) -> dict:
        if self.rate == 0.0:  # no stall: its length means nothing
            return {"rate": 0.0}
        return {"rate": self.rate, "length": self.lengths.to_dict(explicit)}


@dataclass(frozen=True)
class SharedStalls(StallModel):
    share: float = 1.0  # probability that an event stalls a given process
    world: bool = True  # whether the events can stall the world too

    @cached_property  # frozen: asked for every message, computed once
    def is_zero(self) -> bool:
        return self.rate == 0.0 or self.share == 0.0

    def hits(self, process: int) -> bool:
        return not self.is_zero and (process >= 0 or self.world)

    def to_dict(self, explicit: bool = False) -> dict:
        return {**super().to_dict(explicit), "share": self.share, "world": self.world}


@dataclass(frozen=True)
class Stalls:
    """Every process's stalls: ``agents`` for every agent unless ``by_agent`` has its own,
    ``world`` for the world (None: as the agents), and the ``shared`` events."""

    agents: StallModel = StallModel()
    world: StallModel | None = None
    by_agent: Mapping[int, StallModel] = field(default_factory=dict)
    shared: SharedStalls = SharedStalls()

    def of(self, process: int) -> StallModel:
        if process < 0:
            return self.agents if self.world is None else self.world
        return self.by_agent.get(process, self.agents)

    @cached_property  # frozen: asked for every message, computed once
    def is_zero(self) -> bool:
        return (self.agents.is_zero and (self.world is None or self.world.is_zero)
                and all(m.is_zero for m in self.by_agent.values()) and self.shared.is_zero)

    def longest(self, dt: float) -> int:
        """The longest stall in steps any process can have (0: none)."""
        models = [self.agents, self.shared, *self.by_agent.values()]
        models += [self.world] if self.world is not None else []
        return max((max(1, steps(max(m.lengths.values), dt)) for m in models
                    if not m.is_zero), default=0)

    def to_dict(self, explicit: bool = False) -> dict:
        out: dict[str, Any] = self.agents.to_dict(explicit)
        if self.world is not None:
            out["world"] = self.world.to_dict(explicit)
        if self.by_agent:
            out["agent"] = [{"id": a, **m.to_dict(explicit)}
                            for a, m in sorted(self.by_agent.items())]
        return out


class Schedule:
    """The steps one process is stalled at. At step k its own stall starts when u1 < rate dt,
    (u1, u2) = uniforms(seed, 5, process, -2, k), and lasts max(1, steps(length(u2))) steps;
    a shared event happens when e1 < rate dt, (e1, e2) = uniforms(seed, 6, -3, -3, k), lasts
    max(1, steps(length(e2))) steps, and stalls this process when the first uniform of
    (seed, 6, process, -3, k) is below ``share``. Stalls that overlap merge: the process is
    stalled at k while r_k > 0, r_k = max(r_{k-1} - 1, the lengths starting at k), r_{-1} = 0."""

    def __init__(self, stalls: Stalls, seed: int, process: int, dt: float) -> None:
        self.own, self.shared = stalls.of(process), stalls.shared
        self.p_own = self.own.rate * dt
        self.p_shared = self.shared.rate * dt if self.shared.hits(process) else 0.0
        self.seed, self.process, self.dt = seed, process, dt
        self.flags = bytearray()
        self.left = 0
        self.ends = array("q")  # the wake-up step of every stalled step found so far (0: none)

    def _extend(self, upto: int) -> None:
        seed, p, dt = self.seed, self.process, self.dt
        while len(self.flags) <= upto:
            k = len(self.flags)
            length = 0
            if self.p_own > 0.0:
                u1, u2 = uniforms(seed, CODES["stall"], p, OWN, k)
                if u1 < self.p_own:
                    length = max(1, steps(self.own.lengths.draw(u2), dt))
            if self.p_shared > 0.0:
                e1, e2 = uniforms(seed, CODES["shared"], EVERY, EVERY, k)
                if e1 < self.p_shared and \
                        uniforms(seed, CODES["shared"], p, EVERY, k)[0] < self.shared.share:
                    length = max(length, max(1, steps(self.shared.lengths.draw(e2), dt)))
            self.left = max(self.left - 1, length)
            self.flags.append(self.left > 0)
            self.ends.append(0)

    def stalled(self, step: int) -> bool:
        if step < 0:
            return False
        if step >= len(self.flags):
            self._extend(step)
        return bool(self.flags[step])

    def wake(self, step: int) -> int:
        """The first step at or after ``step`` at which the process is not stalled."""
        if not self.stalled(step):
            return step
        if self.ends[step]:
            return self.ends[step]
        end = step
        while self.stalled(end):
            end += 1
        for k in range(step, end):
            self.ends[k] = end
        return end
