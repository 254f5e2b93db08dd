"""The reference simulator: every agent in one process, no networking.

It drives one ``AgentBrain`` per agent (the same class the agent process drives), routes the
three kinds of messages through the latency model exactly as the distributed runtime does,
and integrates the dynamics with ``world.dynamics.step``. A lockstep distributed run of the
same scenario gives the same trajectory, bit for bit.

One step k, in order (all of it at sim time k dt):
1. the world sends each agent its state at step k (sense channel);
2. each agent sends its beacon (peer channel) once its sense messages due at k are in;
3. each agent computes its command from what has been delivered by step k and sends it
   (actuate channel);
4. the world applies, for each agent, the newest command delivered by step k (zero before
   the first one) over [k dt, (k+1) dt).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable

import numpy as np

from agent.brain import AgentBrain, Beacon
from agent.protocol import BeaconMsg, CommandMsg, Keys, Sense, world_state
from world import dynamics
from world.latency import WORLD
from world.scenario import Scenario
from world.trajectory import Trajectory

Progress = Callable[[int, int], None]
Tap = Callable[[str, bytes], None]  # (key, payload): the messages a distributed run would send


def make_brain(scenario: Scenario, agent_id: int) -> AgentBrain:
    """Agent ``agent_id``'s brain, as both the simulator and the agent process build it."""
    initial = {a.id: (a.position, a.velocity) for a in scenario.agents}
    peers = [j for j in scenario.ids if j != agent_id]
    return AgentBrain(agent_id, peers, scenario.neighbours_of(agent_id), scenario.control,
                      initial)


def simulate(scenario: Scenario, progress: Progress | None = None, tap: Tap | None = None,
             run: str = "sim") -> Trajectory:
    """Run ``scenario``. With ``tap``, also hand it every message a distributed run of the same
    scenario would put on the wire (under run id ``run``), byte for byte, in step order."""
    wire = _Wire(tap, Keys(run), scenario) if tap is not None else None
    ids = scenario.ids
    n, steps, dt = scenario.n, scenario.steps, scenario.dt
    lat = scenario.latency
    index = {a: k for k, a in enumerate(ids)}
    brains = [make_brain(scenario, a) for a in ids]
    peer_index = [[index[j] for j in b.peers] for b in brains]

    traj = Trajectory.empty(ids, steps, dt)
    z, v = scenario.initial_state()
    traj.z[0], traj.v[0] = z, v

    held = np.zeros((n, 2))  # the command the world applies, per agent
    held_stamp = [-1] * n
    # step -> messages delivered at that step, per channel
    sense_q: dict[int, list[tuple[int, int, tuple, tuple]]] = defaultdict(list)
    peer_q: dict[int, list[tuple[int, Beacon]]] = defaultdict(list)
    act_q: dict[int, list[tuple[int, int, tuple]]] = defaultdict(list)
    lost = {"sense": 0, "peer": 0, "actuate": 0}  # what latency.lost_counts gives, counted live

    for k in range(steps):
        # 1. sense (Python floats: the agent process gets them off the wire as such)
        zl, vl = z.tolist(), v.tolist()
        for i, a in enumerate(ids):
            due = lat.delivery("sense", WORLD, a, k, dt)
            if due is None:
                lost["sense"] += 1
            else:
                sense_q[due].append((i, k, tuple(zl[i]), tuple(vl[i])))
        if wire:
            wire.sense(k, zl, vl)
        for i, stamp, zi, vi in sense_q.pop(k, ()):
            brains[i].sense(stamp, zi, vi)
        # 2. beacons
        for i, b in enumerate(brains):
            beacon = b.beacon(k)
            if wire:
                wire.beacon(beacon)
            for j in peer_index[i]:
                due = lat.delivery("peer", b.id, ids[j], k, dt)
                if due is None:
                    lost["peer"] += 1
                else:
                    peer_q[due].append((j, beacon))
        for j, beacon in peer_q.pop(k, ()):
            brains[j].hear(beacon)
        # 3. commands
        for i, b in enumerate(brains):
            cmd = b.command()
            traj.gamma[k, i] = cmd.gamma
            traj.beta[k, i] = cmd.beta
            traj.amax[k, i] = cmd.amax_active
            traj.active[k, i, peer_index[i]] = cmd.active
            if wire:
                wire.command(b, k, cmd)
            due = lat.delivery("actuate", b.id, WORLD, k, dt)
            if due is None:
                lost["actuate"] += 1
            else:
                act_q[due].append((i, k, cmd.u))
        # 4. the world
        for i, stamp, u in act_q.pop(k, ()):
            if stamp > held_stamp[i]:
                held_stamp[i] = stamp
                held[i] = u
        traj.u[k] = held
        if wire:
            wire.state(k, zl, vl, held.tolist())
        z, v = dynamics.step(z, v, held, dt)
        traj.z[k + 1], traj.v[k + 1] = z, v
        if progress is not None:
            progress(k + 1, steps)

    if wire:
        wire.state(steps, z.tolist(), v.tolist(), [[0.0, 0.0]] * n)
    traj.stats = {"lost": lost}
    return traj


class _Wire:
    """Encodes what the world and the agents of a distributed run would publish."""

    def __init__(self, tap: Tap, keys: Keys, scenario: Scenario) -> None:
        self.tap, self.keys, self.sc = tap, keys, scenario

    def sense(self, k: int, zl: list, vl: list) -> None:
        for i, a in enumerate(self.sc.ids):
            self.tap(self.keys.sense(a),
                     Sense(a, k, k * self.sc.dt, tuple(zl[i]), tuple(vl[i])).encode())

    def beacon(self, b: Beacon) -> None:
        self.tap(self.keys.beacon(b.sender),
                 BeaconMsg(b.sender, b.step, b.sensed.stamp, b.sensed.z, b.sensed.v).encode())

    def command(self, brain: AgentBrain, k: int, cmd) -> None:
        active = tuple(j for j, on in zip(brain.peers, cmd.active, strict=True) if on)
        self.tap(self.keys.cmd(brain.id), CommandMsg(brain.id, k, cmd.u, cmd.gamma, cmd.beta,
                                                     cmd.amax_active, active).encode())

    def state(self, k: int, zl: list, vl: list, ul: list) -> None:
        self.tap(self.keys.state, world_state(k, k * self.sc.dt, self.sc.ids, zl, vl,
                                              ul).encode())
