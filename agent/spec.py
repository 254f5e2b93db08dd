"""A run as an agent receives it: the facts every process of a run must agree on.

``RunSpec`` is what the world serves on its params query and what every agent builds its
brain from; the world's own ``world.scenario.Scenario`` is a ``RunSpec`` with the file's
name, description and the paper's warnings added. Its wire form (JSON) is in
``agent.protocol``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.latency import LatencyModel
from agent.params import ControlParams

Vec = tuple[float, float]


@dataclass(frozen=True)
class AgentStart:
    """An agent's id and initial state (common knowledge, as in the paper); it starts at
    rest unless a velocity is given."""

    id: int
    position: Vec
    velocity: Vec = (0.0, 0.0)


@dataclass(frozen=True)
class Edge:
    """Edge (R_j, R_i) of the formation graph: agent ``dst`` = i listens to ``src`` = j."""

    src: int
    dst: int
    c: Vec  # c_ji: agent i wants z_i = z_j + c_ji


@dataclass(frozen=True)
class RunSpec:
    dt: float
    duration: float
    control: ControlParams
    agents: tuple[AgentStart, ...]  # sorted by id
    edges: tuple[Edge, ...]
    latency: LatencyModel

    @property
    def n(self) -> int:
        return len(self.agents)

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(a.id for a in self.agents)

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    def neighbours_of(self, agent_id: int) -> tuple[tuple[int, Vec], ...]:
        """(j, c_ji) for every j in N_i, sorted by j so every process sums in one order."""
        return tuple(sorted((e.src, e.c) for e in self.edges if e.dst == agent_id))

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        z = np.array([a.position for a in self.agents], dtype=float)
        v = np.array([a.velocity for a in self.agents], dtype=float)
        return z, v

    def run_spec(self) -> RunSpec:
        """Just the RunSpec part (of a Scenario, say): what goes on the wire."""
        return RunSpec(self.dt, self.duration, self.control, self.agents, self.edges,
                       self.latency)
