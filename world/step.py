"""The world's half of every step, one implementation for the reference simulator and the
world process alike.

At step k the world reads its range sensor for every agent (sensor mode; world/sensing.py)
and sends each its state with the readings. Commands reach the world stamped with the step
they were computed at; the actuate channel's
latency (``agent.latency``) says at which step each is delivered, or that it is lost. At step
k the world delivers what is due, holds for each agent the newest command delivered so far
(by stamp; zero before the first), applies it over [k dt, (k+1) dt) with the exact
zero-order hold of ``world.dynamics``, and keeps the record. The two runtimes differ only in
where the commands come from.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from agent.delivery import Inbox
from agent.errors import FormationError
from agent.latency import WORLD
from agent.spec import RunSpec
from world import dynamics
from world.sensing import RangeSensor, Reading
from world.trajectory import Trajectory


class StateNotFinite(FormationError, ArithmeticError):
    """The world's state holds a NaN or an infinity; str() names the step and the agent."""


class WorldStep:
    def __init__(self, spec: RunSpec, traj: Trajectory) -> None:
        self.lat, self.dt = spec.latency, spec.dt
        self.index = traj.index
        self.traj = traj
        self.z, self.v = spec.initial_state()
        traj.z[0], traj.v[0] = self.z, self.v
        self.held = np.zeros((spec.n, 2))  # the command applied, per agent
        self.held_stamp = [-1] * spec.n
        self.inbox = Inbox()
        self.lost = 0  # commands the actuate channel lost
        self.sensor = RangeSensor(spec)

    def readings(self, k: int, zl: list) -> list[Reading]:
        """What the range sensor reports to each agent at step k (``zl``: the state now, as
        ``z.tolist()``); empty readings in beacons mode."""
        return self.sensor.read(k, self.z, zl)

    def command(self, agent: int, stamp: int, u: tuple[float, float]) -> None:
        """Agent ``agent``'s command computed at step ``stamp`` has reached the world."""
        due = self.lat.delivery("actuate", agent, WORLD, stamp, self.dt)
        if due is None:
            self.lost += 1
        else:
            self.inbox.put(due, (self.index[agent], stamp, u))

    def advance(self, k: int, idle: Iterable[int] = ()) -> None:
        """Step k: deliver, hold, integrate to step k + 1. Agents at the indices ``idle`` get
        zero input (realtime: agents that left)."""
        for i, stamp, u in self.inbox.pop_due(k):
            if stamp > self.held_stamp[i]:
                self.held_stamp[i] = stamp
                self.held[i] = u
        for i in idle:
            self.held[i] = 0.0
        self.traj.u[k] = self.held
        with np.errstate(over="ignore", invalid="ignore"):  # a state that overflows is
            self.z, self.v = dynamics.step(self.z, self.v, self.held, self.dt)  # found next
        if not (np.isfinite(self.z).all() and np.isfinite(self.v).all()):
            bad = np.flatnonzero(~(np.isfinite(self.z).all(axis=1)
                                   & np.isfinite(self.v).all(axis=1)))
            raise StateNotFinite(f"the state of agent {self.traj.ids[int(bad[0])]} is not "
                                 f"finite at step {k + 1}; the run cannot go on")
        self.traj.z[k + 1], self.traj.v[k + 1] = self.z, self.v


Terms = tuple  # (gamma, beta, amax, active ids): what a command was made of


class AppliedTerms:
    """The record of a realtime run (and of its exact replay, ``--latency-from``): row k of
    gamma, beta, active and amax holds the terms of the command the world applied at step k
    (the held one, by its stamp), none for an agent with no command yet or one that left.

    A realtime agent skips the steps it is too late for, so "the command computed at step k"
    may not exist; the command applied does, and the log names it (every STATE's ``held``),
    so the run, its report and its replay all keep the same rows. A lockstep run and a plain
    simulation record the command computed at k (every agent computes every step)."""

    def __init__(self, traj: Trajectory) -> None:
        self.traj = traj
        self.kept: list[dict[int, Terms]] = [{} for _ in traj.ids]  # index -> stamp -> terms

    def keep(self, i: int, stamp: int, terms: Terms) -> None:
        """Agent index i's command of step ``stamp`` has reached the world."""
        self.kept[i][stamp] = terms

    def record(self, k: int, held_stamp: list[int], idle: Iterable[int] = ()) -> None:
        """Row k from the commands held at step k (after ``WorldStep.advance(k)``); what is
        older than a held command is forgotten (it can never be held again)."""
        idle = set(idle)
        for i, stamp in enumerate(held_stamp):
            kept = self.kept[i]
            if stamp < 0:
                continue
            terms = kept.get(stamp)
            if terms is not None and i not in idle:
                self.traj.record_command(k, i, *terms)
            for s in [s for s in kept if s < stamp]:
                del kept[s]
