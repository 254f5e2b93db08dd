"""A run as an agent receives it: the facts every process of a run must agree on.

``RunSpec`` is what the world serves on its params query and what every agent builds its
brain from; the world's own ``world.scenario.Scenario`` is a ``RunSpec`` with the file's
name, description and the paper's warnings added. Its wire form (JSON) is in
``agent.protocol``.
"""

from __future__ import annotations

from dataclasses import dataclass

from agent.latency import LatencyModel
from agent.params import ControlParams
from agent.sensing import SENSOR, Sensing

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
    sensing: Sensing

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

    def hears(self, agent_id: int) -> tuple[int, ...]:
        """Whose beacons agent i hears: its in-neighbours N_i in sensor mode (the graph is the
        communication), every other agent in beacons mode."""
        if self.sensing.mode == SENSOR:
            return tuple(sorted({e.src for e in self.edges if e.dst == agent_id}))
        return tuple(a for a in self.ids if a != agent_id)

    def heard_by(self, agent_id: int) -> tuple[int, ...]:
        """Who hears agent j's beacons (its out-neighbours, or everyone else)."""
        if self.sensing.mode == SENSOR:
            return tuple(sorted({e.dst for e in self.edges if e.src == agent_id}))
        return tuple(a for a in self.ids if a != agent_id)

    def beacon_links(self) -> list[tuple[int, int]]:
        """Every (sender, receiver) pair a beacon travels on."""
        return [(j, i) for i in self.ids for j in self.hears(i)]

    def lost_counts(self) -> dict[str, int]:
        """The messages of each channel the latency model loses in this run."""
        return self.latency.lost(self.ids, self.steps, self.dt, self.beacon_links())

    def initial_state(self):
        """(z, v) as (n, 2) numpy arrays, rows in the order of ``ids``."""
        import numpy as np  # the agent process never needs numpy: it costs memory

        z = np.array([a.position for a in self.agents], dtype=float)
        v = np.array([a.velocity for a in self.agents], dtype=float)
        return z, v

    def run_spec(self) -> RunSpec:
        """Just the RunSpec part (of a Scenario, say): what goes on the wire."""
        return RunSpec(self.dt, self.duration, self.control, self.agents, self.edges,
                       self.latency, self.sensing)
