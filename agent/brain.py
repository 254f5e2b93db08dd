"""What one agent knows of the world, and how it turns that into a command.

An ``AgentBrain`` holds agent i's view: its own state as last sensed (with, in sensor mode,
what its range sensor reported with it), and the last beacon of each agent it hears.
Messages may arrive late or out of order; the view keeps the newest by send stamp and never
goes back in time. The reference simulator and the agent process both drive a brain
with the messages delivered to it and call ``command``; that is why their trajectories agree
bit for bit.

Before anything has been delivered, the view holds the scenario's initial states: the
initial conditions are common knowledge, as they are in the paper.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from agent import sensing
from agent.control import Command, control
from agent.formation import Neighbour
from agent.params import ControlParams
from agent.spec import RunSpec

Vec = tuple[float, float]

PRIOR = -1  # stamp of the initial states: any real message (stamp >= 0) is newer


@dataclass(frozen=True)
class Known:
    """A state as known to someone: stamp of the message it came with, position, velocity."""

    stamp: int
    z: Vec
    v: Vec


@dataclass(frozen=True)
class Beacon:
    """What agent ``sender`` tells everyone at step ``step``: its own state as it last sensed
    it, with the stamp of that sensing."""

    sender: int
    step: int
    sensed: Known


class AgentBrain:
    def __init__(
        self,
        agent_id: int,
        peers: Sequence[int],
        neighbours: Sequence[tuple[int, Vec]],
        params: ControlParams,
        initial: Mapping[int, tuple[Vec, Vec]],
        sensed: Sequence[tuple[int, Vec]] | None = None,
    ) -> None:
        """peers: the agents whose beacons it hears; neighbours: (j, c_ji) for j in N_i, sorted
        by j; sensed: in sensor mode, what its range sensor reports before any reading has
        arrived (None in beacons mode: the avoidance then uses the peers' beacons)."""
        self.id = agent_id
        self.params = params
        self.peers = tuple(sorted(peers))
        self.neighbours = tuple(neighbours)
        z, v = initial[agent_id]
        self.own = Known(PRIOR, z, v)
        self.heard: dict[int, tuple[int, Known]] = {
            j: (PRIOR, Known(PRIOR, *initial[j])) for j in self.peers}
        self.sensed = None if sensed is None else tuple(sensed)

    def sense(self, stamp: int, z: Vec, v: Vec,
              sensed: Sequence[tuple[int, Vec]] = ()) -> None:
        """The world's report of agent i's own state at step ``stamp`` (and, in sensor mode,
        of the agents its range sensor found then)."""
        if stamp > self.own.stamp:
            self.own = Known(stamp, z, v)
            if self.sensed is not None:
                self.sensed = tuple(sensed)

    def hear(self, beacon: Beacon) -> None:
        """A peer's beacon; an older one than what is known is ignored."""
        last = self.heard.get(beacon.sender)
        if last is not None and beacon.step > last[0]:
            self.heard[beacon.sender] = (beacon.step, beacon.sensed)

    def beacon(self, step: int) -> Beacon:
        return Beacon(self.id, step, self.own)

    def avoided(self) -> tuple[int, ...]:
        """The ids of the agents the avoidance term looks at now (``Command.active`` is
        aligned with them): the sensed ones, or in beacons mode every peer."""
        return self.peers if self.sensed is None else sensing.ids_of(self.sensed)

    def command(self) -> Command:
        """u_i from the current view (eq. 8 with the Section 4 bound)."""
        nbrs = []
        for j, c in self.neighbours:
            k = self.heard[j][1]
            nbrs.append(Neighbour(k.z, k.v, c))
        if self.sensed is None:
            others = [self.heard[j][1].z for j in self.peers]
        else:
            others = [z for _, z in self.sensed]
        return control(self.own.z, self.own.v, nbrs, others, self.params)

    def active_ids(self, cmd: Command) -> tuple[int, ...]:
        """The agents whose delta_ij was on in ``cmd``, the command just computed."""
        return tuple(j for j, on in zip(self.avoided(), cmd.active, strict=True) if on)


def make_brain(spec: RunSpec, agent_id: int) -> AgentBrain:
    """Agent ``agent_id``'s brain, as both the simulator and the agent process build it."""
    initial = {a.id: (a.position, a.velocity) for a in spec.agents}
    sensed = None
    if spec.sensing.mode == sensing.SENSOR:
        sensed = sensing.prior(agent_id, ((a, zv[0]) for a, zv in initial.items()),
                               spec.sensing.range_of(agent_id))
    # its own law: in a heterogeneous team, the run's with the values it has of its own
    return AgentBrain(agent_id, spec.hears(agent_id), spec.neighbours_of(agent_id),
                      spec.control_of(agent_id), initial, sensed)
