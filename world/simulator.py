"""The reference simulator: every agent in one process, no networking.

It drives one ``AgentBrain`` per agent (the same class the agent process drives), routes the
three kinds of messages through the latency model exactly as the distributed runtime does,
and steps the world with ``world.step.WorldStep``, as the world process does. A lockstep
distributed run of the same scenario gives the same trajectory, bit for bit.

One step k, in order (all of it at sim time k dt):
1. the world sends each agent its state at step k with, in sensor mode, the readings of its
   range sensor (sense channel);
2. each agent sends its beacon (peer channel: to every agent in beacons mode, along the
   formation graph in sensor mode) once its sense messages due at k are in;
3. each agent computes its command from what has been delivered by step k and sends it
   (actuate channel);
4. the world applies, for each agent, the newest command delivered by step k (zero before
   the first one) over [k dt, (k+1) dt).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable

from agent.brain import AgentBrain, Beacon, make_brain
from agent.control import Command
from agent.latency import WORLD
from agent.protocol import BeaconMsg, CommandMsg, Keys, Sense, world_state
from agent.spec import RunSpec
from world.sensing import Reading
from world.step import AppliedTerms, WorldStep
from world.trajectory import Trajectory

Progress = Callable[[int, int], None]
Tap = Callable[[str, bytes], None]  # (key, payload): the messages a distributed run would send


def simulate(spec: RunSpec, progress: Progress | None = None, tap: Tap | None = None,
             run: str = "sim") -> Trajectory:
    """Run ``spec`` (a Scenario). With ``tap``, also hand it every message a distributed run
    of the same scenario would put on the wire (under run id ``run``), byte for byte, in step
    order."""
    wire = _Wire(tap, Keys(run), spec) if tap is not None else None
    traj = Trajectory.empty(spec.ids, spec.steps, spec.dt)
    world = WorldStep(spec, traj)
    agents = _Agents(spec, wire)
    # a realtime run's own fates: its record, the terms of the commands applied (step.py)
    applied = AppliedTerms(traj) if getattr(spec.latency, "records_applied", False) else None
    for k in range(spec.steps):
        zl, vl = world.z.tolist(), world.v.tolist()
        agents.sense(k, zl, vl, world.readings(k, zl))  # 1.
        agents.beacons(k)  # 2.
        for i, b, cmd, active in agents.commands():  # 3.
            if applied is None:
                traj.record_command(k, i, cmd.gamma, cmd.beta, cmd.amax_active, active)
            else:
                applied.keep(i, k, (cmd.gamma, cmd.beta, cmd.amax_active, active))
            world.command(b.id, k, cmd.u)
        idle = spec.latency.idle(k)
        world.advance(k, idle)  # 4.
        if applied is not None:
            applied.record(k, world.held_stamp, idle)
        if wire:
            wire.state(k, zl, vl, traj.u[k].tolist(), list(world.held_stamp))
        if progress is not None:
            progress(k + 1, spec.steps)
    if wire:
        wire.state(spec.steps, world.z.tolist(), world.v.tolist(), [[0.0, 0.0]] * spec.n)
    traj.stats = {"lost": {**agents.lost, "actuate": world.lost}}
    return traj


class _Agents:
    """Every agent's brain, and the sense and peer channels between them and the world."""

    def __init__(self, spec: RunSpec, wire: _Wire | None) -> None:
        self.spec, self.wire = spec, wire
        index = {a: k for k, a in enumerate(spec.ids)}
        self.brains = [make_brain(spec, a) for a in spec.ids]
        self.listeners = [[index[j] for j in spec.heard_by(a)] for a in spec.ids]
        # step -> messages delivered at that step, per channel
        self.sense_q: dict[int, list[tuple[int, int, tuple, tuple, Reading]]] = \
            defaultdict(list)
        self.peer_q: dict[int, list[tuple[int, Beacon]]] = defaultdict(list)
        self.lost = {"sense": 0, "peer": 0}  # what latency.lost_counts gives, counted live
        self.k = 0

    def sense(self, k: int, zl: list, vl: list, readings: list[Reading]) -> None:
        """The world sends each agent its state and readings (Python floats: the agent
        process gets them off the wire as such); what is due at k is delivered."""
        self.k = k
        lat, dt = self.spec.latency, self.spec.dt
        for i, a in enumerate(self.spec.ids):
            due = lat.delivery("sense", WORLD, a, k, dt)
            if due is None:
                self.lost["sense"] += 1
            else:
                self.sense_q[due].append((i, k, tuple(zl[i]), tuple(vl[i]), readings[i]))
        if self.wire:
            self.wire.sense(k, zl, vl, readings)
        for i, stamp, zi, vi, seen in self.sense_q.pop(k, ()):
            self.brains[i].sense(stamp, zi, vi, seen)

    def beacons(self, k: int) -> None:
        lat, dt, ids = self.spec.latency, self.spec.dt, self.spec.ids
        for i, b in enumerate(self.brains):
            beacon = b.beacon(k)
            if self.wire:
                self.wire.beacon(beacon)
            for j in self.listeners[i]:
                due = lat.delivery("peer", b.id, ids[j], k, dt)
                if due is None:
                    self.lost["peer"] += 1
                else:
                    self.peer_q[due].append((j, beacon))
        for j, beacon in self.peer_q.pop(k, ()):
            self.brains[j].hear(beacon)

    def commands(self):
        """(index, brain, command, active peer ids) of every agent at the current step."""
        for i, b in enumerate(self.brains):
            cmd = b.command()
            active = b.active_ids(cmd)
            if self.wire:
                self.wire.command(b, self.k, cmd, active)
            yield i, b, cmd, active


class _Wire:
    """Encodes what the world and the agents of a distributed run would publish."""

    def __init__(self, tap: Tap, keys: Keys, spec: RunSpec) -> None:
        self.tap, self.keys, self.spec = tap, keys, spec

    # sent_ns is the sender's clock in a real run; a simulated run has none and writes 0.

    def sense(self, k: int, zl: list, vl: list, readings: list[Reading]) -> None:
        for i, a in enumerate(self.spec.ids):
            self.tap(self.keys.sense(a), Sense(a, k, k * self.spec.dt, 0, tuple(zl[i]),
                                               tuple(vl[i]), readings[i]).encode())

    def beacon(self, b: Beacon) -> None:
        self.tap(self.keys.beacon(b.sender), BeaconMsg(b.sender, b.step, b.sensed.stamp, 0,
                                                       b.sensed.z, b.sensed.v).encode())

    def command(self, brain: AgentBrain, k: int, cmd: Command, active: tuple[int, ...]) -> None:
        self.tap(self.keys.cmd(brain.id), CommandMsg(
            brain.id, k, 0, cmd.u, cmd.gamma, cmd.beta, cmd.amax_active, active,
            brain.own.stamp).encode())

    def state(self, k: int, zl: list, vl: list, ul: list, held: list | None = None) -> None:
        self.tap(self.keys.state, world_state(k, k * self.spec.dt, self.spec.ids, zl, vl,
                                              ul, held).encode())
