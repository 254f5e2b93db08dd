"""The world's half of a step (world/step.py), which both runtimes share."""

from __future__ import annotations

import numpy as np

from agent.latency import WORLD
from world import scenario
from world.step import WorldStep
from world.trajectory import Trajectory

from .conftest import TWO


def _world(overrides):
    sc = scenario.load(TWO, ["scenario.duration=0.2", *overrides])
    traj = Trajectory.empty(sc.ids, sc.steps, sc.dt)
    return sc, traj, WorldStep(sc, traj)


def test_the_newest_delivered_command_is_held_and_an_older_one_never_replaces_it():
    sc, traj, world = _world(["latency.actuate.jitter=0.05", "latency.seed=1"])
    lat = sc.latency
    due = {k: lat.delivery("actuate", 1, WORLD, k, sc.dt) for k in range(20)}
    # find two commands of agent 1 that arrive out of order: s1 < s2, due(s1) > due(s2)
    s1, s2 = next((a, b) for a in range(20) for b in range(a + 1, 20)
                  if due[a] is not None and due[b] is not None and due[a] > due[b])
    world.command(1, s1, (1.0, 0.0))
    world.command(1, s2, (2.0, 0.0))
    for k in range(sc.steps):
        world.advance(k)
    u = traj.u[:, 0, 0]
    assert u[due[s2]] == 2.0 and u[due[s1]] == 2.0  # the older one came later: ignored
    assert not u[:due[s2]].any()  # zero until the first delivery


def test_a_lost_command_is_counted_and_never_applied():
    sc, traj, world = _world(["latency.actuate.loss=0.5", "latency.seed=2"])
    lost = [k for k in range(sc.steps)
            if sc.latency.delivery("actuate", 2, WORLD, k, sc.dt) is None]
    for k in range(sc.steps):
        world.command(2, k, (float(k + 1), 0.0))
        world.advance(k)
    applied = set(traj.u[:, 1, 0].tolist())
    assert lost and world.lost == len(lost)
    assert not applied & {float(k + 1) for k in lost}


def test_idle_agents_get_zero_input_and_the_hold_is_integrated_exactly():
    sc, traj, world = _world([])
    world.command(1, 0, (1.0, -1.0))
    world.command(2, 0, (0.5, 0.5))
    world.advance(0, idle=[1])
    assert traj.u[0].tolist() == [[1.0, -1.0], [0.0, 0.0]]
    z0, v0 = sc.initial_state()
    assert np.array_equal(traj.z[1], z0 + v0 * sc.dt + traj.u[0] * (0.5 * sc.dt * sc.dt))
