"""The range sensor: how an agent learns of the agents it must avoid (Section 3.2).

In the paper, D "is the sensing distance": agent i avoids the agents it senses within D,
and talks only to its neighbours in the formation graph. Two modes:

- ``sensor`` (the default): every step the world measures, for each agent i, the agents
  within ``range`` of it (true positions at that step) and sends them to i with i's own state,
  under the sense channel's latency. The avoidance term uses exactly those. Beacons go only
  along the formation graph.
- ``beacons``: every agent hears every other agent's beacon and avoids from those, so a peer
  delay reaches the avoidance term too (communication-based avoidance).

At zero latency the two give the same trajectory bit for bit: the positions used are the
same floats, taken in the same (id) order.

Measurement noise, off by default, is uniform on [-noise, noise] per coordinate, a hash of
the latency model's seed, the sensed and the sensing agent and the step (the style of
``agent.latency``), so every run of a scenario measures the same.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from agent.latency import SENSOR_CODE, uniforms

Vec = tuple[float, float]
SENSOR, BEACONS = "sensor", "beacons"
MODES = (SENSOR, BEACONS)


@dataclass(frozen=True)
class Sensing:
    mode: str = SENSOR
    range: float = 1.0  # [m]; the scenario loader defaults it to the controller's D
    noise: float = 0.0  # [m], half-width of the uniform measurement error per coordinate
    # (id, range) of the agents whose sensor reaches elsewhere (an agent with a D of its own
    # and no sensing.range in the scenario senses to its own D), sorted by id
    ranges: tuple[tuple[int, float], ...] = ()

    def range_of(self, agent: int) -> float:
        """How far agent ``agent``'s range sensor reaches."""
        for a, r in self.ranges:
            if a == agent:
                return r
        return self.range


def within(zi: Vec, zj: Vec, rng: float) -> bool:
    """z_j is within ``rng`` of z_i, computed as the avoidance term computes d_ij (p_ij =
    x_j - x_i, q_ij = y_j - y_i, d_ij = sqrt(p p + q q)), so that the sensor and the controller
    agree on the edge; numpy computes the same formula bit for bit (world/sensing.py)."""
    p = float(zj[0]) - float(zi[0])  # Python floats: an overflow is inf, never a warning
    q = float(zj[1]) - float(zi[1])
    return math.sqrt(p * p + q * q) <= rng


def noise(seed: int, sensing: int, sensed: int, step: int, amplitude: float) -> Vec:
    """The measurement error of agent ``sensing``'s reading of ``sensed`` at ``step``."""
    u1, u2 = uniforms(seed, SENSOR_CODE, sensed, sensing, step)
    return (amplitude * (2.0 * u1 - 1.0), amplitude * (2.0 * u2 - 1.0))


def measured(z: Vec, seed: int, sensing: int, sensed: int, step: int, amplitude: float) -> Vec:
    """What the sensor reports for a true position ``z`` (``z`` itself without noise)."""
    if amplitude == 0.0:
        return z
    nx, ny = noise(seed, sensing, sensed, step, amplitude)
    return (z[0] + nx, z[1] + ny)


def prior(agent: int, positions: Iterable[tuple[int, Vec]], rng: float
          ) -> tuple[tuple[int, Vec], ...]:
    """What agent ``agent`` knows it senses before any reading arrives: the agents within
    range at their initial positions (common knowledge, as in the paper), by id."""
    pos = dict(positions)
    zi = pos[agent]
    return tuple((j, z) for j, z in sorted(pos.items()) if j != agent and within(zi, z, rng))


def ids_of(readings: Sequence[tuple[int, Vec]]) -> tuple[int, ...]:
    return tuple(j for j, _ in readings)
