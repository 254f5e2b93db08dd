"""The communication latency model, in simulation time, shared by every kind of run.

Three channels: ``sense`` (world -> agent i: its own state), ``peer`` (agent j -> agent i:
j's beacon) and ``actuate`` (agent i -> world: its command). A message sent at step k on a
link gets a delay ``delay + jitter * U1`` seconds and is lost when ``U2 < loss``, U1 and U2
uniform on [0, 1). It is delivered at the first step at or after its send time plus its
delay: step k + ceil(delay / dt) (computed with a tolerance of 1e-9 steps, so that 0.05 s at
dt = 0.01 s is 5 steps and not 6). A lost message is never delivered.

U1 and U2 are not drawn from a stateful generator: they are a hash (splitmix64) of the seed,
the channel, the sender, the receiver and the send step. So whoever receives a message, the
reference simulator or a real agent process, computes the same fate for it, in any order,
with no shared state. docs/latency.md states the model with a worked example.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

CHANNELS = ("sense", "peer", "actuate")
WORLD = -1  # the world's id on the sense and actuate links
_CHANNEL_CODE = {"sense": 1, "peer": 2, "actuate": 3}
SENSOR_CODE = 4  # the range sensor's measurement noise draws from the same hash (agent/sensing.py)
_MASK = (1 << 64) - 1
_STEP_TOL = 1e-9


@dataclass(frozen=True)
class LinkModel:
    delay: float = 0.0  # [s]
    jitter: float = 0.0  # [s], uniform extra delay on [0, jitter)
    loss: float = 0.0  # probability in [0, 1)

    @property
    def is_zero(self) -> bool:
        return self.delay == 0.0 and self.jitter == 0.0 and self.loss == 0.0


@dataclass(frozen=True)
class LatencyModel:
    sense: LinkModel = LinkModel()
    peer: LinkModel = LinkModel()
    actuate: LinkModel = LinkModel()
    links: dict[tuple[int, int], LinkModel] = field(default_factory=dict)  # peer (from, to)
    seed: int = 0

    @property
    def is_zero(self) -> bool:
        return (self.sense.is_zero and self.peer.is_zero and self.actuate.is_zero
                and all(m.is_zero for m in self.links.values()))

    def link(self, channel: str, src: int, dst: int) -> LinkModel:
        if channel == "peer":
            return self.links.get((src, dst), self.peer)
        return self.sense if channel == "sense" else self.actuate

    def min_delay_steps(self, channel: str, src: int, dst: int, dt: float) -> int:
        """No message on this link can arrive sooner than this many steps after it was sent."""
        return _steps(self.link(channel, src, dst).delay, dt)

    def delivery(self, channel: str, src: int, dst: int, step: int, dt: float) -> int | None:
        """The step at which a message sent at ``step`` is delivered, or None if it is lost."""
        m = self.link(channel, src, dst)
        if m.is_zero:
            return step
        u1, u2 = uniforms(self.seed, _CHANNEL_CODE[channel], src, dst, step)
        if u2 < m.loss:
            return None
        return step + _steps(m.delay + m.jitter * u1, dt)

    def max_delay(self) -> float:
        every = [self.sense, self.peer, self.actuate, *self.links.values()]
        return max(m.delay + m.jitter for m in every)

    def describe(self) -> str:
        return f"communication latency up to {self.max_delay():g} s (and loss)"

    def idle(self, step: int) -> tuple[int, ...]:
        """Indices of the agents the world gives zero input at ``step``: none in the model
        (a replayed realtime run has those that left; world/fates.py)."""
        return ()

    def lost(self, ids: tuple[int, ...], steps: int, dt: float,
             peer_links: list[tuple[int, int]] | None = None) -> dict[str, int]:
        return lost_counts(self, ids, steps, dt, peer_links)

    def to_dict(self) -> dict:
        return {
            "seed": self.seed,
            **{ch: vars_(getattr(self, ch)) for ch in CHANNELS},
            "links": [{"from": a, "to": b, **vars_(m)} for (a, b), m in sorted(self.links.items())],
        }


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
            if model.link(ch, src, dst).loss == 0.0:
                continue
            out[ch] += sum(model.delivery(ch, src, dst, k, dt) is None for k in range(steps))
    return out


def vars_(m: LinkModel) -> dict:
    return {"delay": m.delay, "jitter": m.jitter, "loss": m.loss}


def _steps(seconds: float, dt: float) -> int:
    """ceil(seconds / dt), forgiving the rounding of a whole number of steps."""
    return max(0, math.ceil(seconds / dt - _STEP_TOL))


def _mix(x: int) -> int:
    """splitmix64's finaliser: a bijection of 64-bit integers that scrambles every bit."""
    x = (x + 0x9E3779B97F4A7C15) & _MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK
    return x ^ (x >> 31)


@functools.lru_cache(maxsize=65536)
def _link_hash(seed: int, channel: int, src: int, dst: int) -> int:
    """The hash of a link, computed once: each message then costs two mixes, not six."""
    h = _mix(seed & _MASK)
    for part in (channel, src, dst):
        h = _mix(h ^ (part & _MASK))
    return h


def uniforms(seed: int, channel: int, src: int, dst: int, step: int) -> tuple[float, float]:
    """Two independent uniforms on [0, 1), a pure function of their five arguments."""
    h = _mix(_link_hash(seed, channel, src, dst) ^ (step & _MASK))
    h2 = _mix(h ^ 0x5DEECE66D)
    return (h >> 11) * 2.0**-53, (h2 >> 11) * 2.0**-53
