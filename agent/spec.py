"""A run as an agent receives it: the facts every process of a run must agree on.

``RunSpec`` is what the world serves on its params query and what every agent builds its
brain from; the world's own ``world.scenario.Scenario`` is a ``RunSpec`` with the file's
name, description and the paper's warnings added. Its wire form (JSON) is in
``agent.protocol``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

from agent.latency import LatencyModel
from agent.params import OWN_KEYS, ControlParams
from agent.sensing import SENSOR, Sensing

Vec = tuple[float, float]


@dataclass(frozen=True)
class AgentStart:
    """An agent's id and initial state (common knowledge, as in the paper); it starts at
    rest unless a velocity is given. ``law``: the values of ``agent.params.OWN_KEYS`` it has
    of its own, (key, value) sorted by key (a heterogeneous team); empty, the run's."""

    id: int
    position: Vec
    velocity: Vec = (0.0, 0.0)
    law: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        for key, _ in self.law:
            if key not in OWN_KEYS:
                raise ValueError(f"agent {self.id}: {key!r} is not a value an agent sets for "
                                 f"itself ({', '.join(OWN_KEYS)})")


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

    @cached_property
    def _laws(self) -> dict[int, ControlParams]:
        # one ControlParams per agent with values of its own; the others share the run's
        return {a.id: replace(self.control, **dict(a.law)) for a in self.agents if a.law}

    def control_of(self, agent_id: int) -> ControlParams:
        """Agent i's law: the run's, with the values it has of its own."""
        return self._laws.get(agent_id, self.control)

    @property
    def laws(self) -> tuple[ControlParams, ...]:
        """Every agent's law, in the order of ``ids``."""
        return tuple(self.control_of(a) for a in self.ids)

    @property
    def heterogeneous(self) -> bool:
        """Some agent has a value of the law that is not the run's."""
        return any(p != self.control for p in self._laws.values())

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
