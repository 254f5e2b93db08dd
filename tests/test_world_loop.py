"""The world process's real loop (``WorldNode.run``) on the in-memory bus, with the test
playing the agents by hand, and a whole run of real world and agent loops in one process.

The same loops on real Zenoh, in real processes, are in tests/test_distributed.py."""

from __future__ import annotations

import numpy as np
import pytest

from agent.memory_bus import MemoryNetwork
from agent.node import AgentNode, Timing
from agent.protocol import CommandMsg, Keys, Sense, Status, WorldState
from world import scenario, simulator
from world.node import RunFailed, WorldNode, WorldTiming

from .conftest import CONFIGS, TEN, TWO
from .loops import Loop, expect

KEYS = Keys("w")
SHORT = ["scenario.duration=0.05"]  # five steps
LATENCY = [
    "latency.seed=3",
    "latency.sense.delay=0.02", "latency.sense.jitter=0.01", "latency.sense.loss=0.1",
    "latency.peer.delay=0.03", "latency.peer.jitter=0.02", "latency.peer.loss=0.1",
    "latency.actuate.delay=0.01", "latency.actuate.jitter=0.02", "latency.actuate.loss=0.1",
]


class World:
    """The world's loop running on a memory network; the test plays agents 1 and 2."""

    def __init__(self, overrides=(), mode="lockstep", timing=None, config=TWO):
        self.sc = scenario.load(config, [*SHORT, *overrides])
        self.net = MemoryNetwork()
        self.agents = {a: self.net.bus(f"agent {a}") for a in self.sc.ids}
        self.senses = {a: b.channel(KEYS.sense(a)) for a, b in self.agents.items()}
        self.states = self.agents[1].channel(KEYS.state)
        self.reports: list[dict] = []
        timing = timing or WorldTiming(start_timeout=2.0, step_timeout=2.0, leave_timeout=0.1)
        self.node = WorldNode(self.net.bus("world"), KEYS, self.sc, mode, self.reports.append,
                              timing=timing)
        self.loop = Loop(self.node.run)

    def join_all(self) -> None:
        for a, bus in self.agents.items():
            bus.token(KEYS.agent_alive(a))
            bus.token(KEYS.agent_ready(a))

    def sense(self, a: int) -> Sense:
        return Sense.decode(expect(self.agents[a], self.senses[a])[1])

    def command(self, a: int, k: int, u=(0.0, 0.0), payload=None) -> None:
        msg = CommandMsg(a, k, 0, u, (0.0, 0.0), (0.0, 0.0), False, ())
        self.agents[a].publisher(KEYS.cmd(a)).put(msg.encode() if payload is None else payload)

    def play(self, steps: int, u=lambda a, k: (0.0, 0.0), skip=()) -> None:
        """Answer every sense of ``steps`` steps with the command ``u(a, k)``, except for
        the (agent, step) pairs in ``skip``."""
        for k in range(steps):
            for a in self.sc.ids:
                assert self.sense(a).step == k
                if (a, k) not in skip:
                    self.command(a, k, u(a, k))


def test_lockstep_applies_each_command_over_its_step_and_reports_the_state():
    w = World()
    w.join_all()
    w.play(5, u=lambda a, k: (0.1 * k, -0.2 if a == 1 else 0.2))
    traj = w.loop.join()
    for k in range(5):
        assert tuple(traj.u[k, 0]) == (0.1 * k, -0.2) and tuple(traj.u[k, 1]) == (0.1 * k, 0.2)
    ref_z = traj.z[0].copy()
    ref_v = traj.v[0].copy()
    for k in range(5):  # the exact zero-order hold, step by step
        ref_z = ref_z + ref_v * 0.01 + traj.u[k] * (0.5 * 0.01 * 0.01)
        ref_v = ref_v + traj.u[k] * 0.01
    assert np.array_equal(traj.z[5], ref_z) and np.array_equal(traj.v[5], ref_v)
    states = []
    while (got := w.agents[1].try_recv(w.states)) is not None:
        states.append(WorldState.decode(got[1]))
    assert [s.step for s in states] == [0, 1, 2, 3, 4, 5]
    assert states[-1].agents[0].z == tuple(traj.z[5, 0])


def test_actuate_latency_delivers_a_command_at_its_due_step():
    w = World(["latency.actuate.delay=0.02"])  # two steps
    w.join_all()
    w.play(5, u=lambda a, k: (0.25 * (k + 1), 0.0))  # within the run's a_max (2)
    traj = w.loop.join()
    assert traj.u[:, 0, 0].tolist() == [0.0, 0.0, 0.25, 0.5, 0.75]  # held at zero until due


def test_a_lockstep_run_waits_for_every_command_and_names_who_is_missing():
    w = World(timing=WorldTiming(start_timeout=2.0, step_timeout=0.3, leave_timeout=0.1))
    w.join_all()
    w.play(2, skip={(2, 1)})
    with pytest.raises(RunFailed, match="no command for step 1 from agents 2 within 0.3 s"):
        w.loop.join()


def test_an_agent_that_leaves_a_lockstep_run_fails_it():
    w = World()
    w.join_all()
    w.play(1)
    assert w.sense(1).step == 1
    w.agents[2].close()
    with pytest.raises(RunFailed, match="agent 2 left the run at step 1"):
        w.loop.join()


def test_an_agent_that_leaves_a_realtime_run_is_integrated_with_zero_input():
    w = World(["scenario.duration=0.3"], mode="realtime")
    w.join_all()
    assert w.sense(2).step == 0  # the run has started
    w.command(2, 0, (1.0, 1.0))
    w.agents[2].close()
    traj = w.loop.join()
    dead = traj.stats["realtime"]["dead_agents"]
    assert list(dead) == ["2"]
    assert not traj.u[dead["2"]:, 1].any()


def test_malformed_commands_are_counted_and_ignored():
    w = World()
    w.join_all()
    assert w.sense(1).step == w.sense(2).step == 0  # the run has started: the world listens
    for payload in (b"", b"junk", CommandMsg(2, 0, 0, (9.0, 9.0), (0, 0), (0, 0), False,
                                             ()).encode()):
        w.command(1, 0, payload=payload)  # garbage, and agent 2's command on agent 1's key
    w.command(1, 0)
    w.command(2, 0)
    for k in range(1, 5):
        for a in (1, 2):
            assert w.sense(a).step == k
            w.command(a, k)
    traj = w.loop.join()
    assert traj.stats["malformed_messages"] == 3
    assert not traj.u.any()


def test_agents_that_never_get_ready_are_named():
    w = World(timing=WorldTiming(start_timeout=0.3))
    w.agents[1].token(KEYS.agent_ready(1))
    with pytest.raises(RunFailed, match="agents 2 of run 'w' did not become ready"):
        w.loop.join()


def test_the_world_answers_the_params_query_with_the_run_spec():
    from agent.discovery import fetch_params

    w = World(mode="realtime")
    params = fetch_params(w.agents[1], KEYS, wait=2.0)
    assert params.spec == w.sc.run_spec() and params.run["mode"] == "realtime"
    w.join_all()
    w.play(5)
    w.loop.join()


SWARM = CONFIGS / "swarm_25.toml"


@pytest.mark.parametrize("mode", ["sensor", "beacons"])
@pytest.mark.parametrize("config, overrides", [(TWO, []), (TWO, LATENCY),
                                               (TEN, ["scenario.duration=0.3", *LATENCY]),
                                               (SWARM, ["scenario.duration=0.15", *LATENCY])],
                         ids=["two", "two-latency", "ten-latency", "swarm25-latency"])
def test_a_whole_run_of_real_loops_in_one_process_equals_the_reference(config, overrides,
                                                                       mode):
    """The world's loop and every agent's loop, each on its own endpoint of one memory
    network: lockstep makes the outcome independent of scheduling, bit for bit. Each agent
    counts what it receives: in sensor mode beacons come only from N_i, and a step delivers
    N senses + |E| beacons + N commands."""
    sc = scenario.load(config, ["scenario.duration=0.3", *overrides, f"sensing.mode={mode}"])
    net = MemoryNetwork()
    world = WorldNode(net.bus("world"), KEYS, sc, "lockstep", lambda ev: None,
                      timing=WorldTiming(start_timeout=10.0, leave_timeout=5.0))
    world_loop = Loop(world.run)
    buses = [net.bus(f"agent {a}") for a in sc.ids]
    agents = [Loop(AgentNode(bus, KEYS, a, sc.run_spec(), "lockstep", print,
                             Timing(hello_period=0.01)).run)
              for a, bus in zip(sc.ids, buses, strict=True)]
    traj = world_loop.join(60)
    world.publish_status("done", sc.steps, {})
    assert [a.join() for a in agents] == [0] * sc.n
    for bus in buses:
        bus.close()  # as the agent processes exit
    world.wait_for_agents_to_leave()
    ref = simulator.simulate(sc)
    assert traj.same_as(ref)
    assert np.array_equal(traj.active, ref.active) and np.array_equal(traj.beta, ref.beta)
    got = world.deliveries()
    heard = {a: {int(j) for j in got["beacons_by_receiver"][str(a)]} for a in sc.ids}
    links = len(sc.edges) if mode == "sensor" else sc.n * (sc.n - 1)
    if mode == "sensor":
        assert all(heard[a] == {e.src for e in sc.edges if e.dst == a} for a in sc.ids)
    if not overrides:
        assert got["per_step"] == sc.n + links + sc.n
    else:  # a beacon that cannot be due before the end need not have arrived by then
        assert sc.n + links * 0.5 + sc.n <= got["per_step"] <= sc.n + links + sc.n


def test_status_reports_progress_without_nulls():
    w = World(timing=WorldTiming(start_timeout=2.0, step_timeout=2.0, progress_period=0.0,
                                 leave_timeout=0.1))
    status = w.agents[1].channel(KEYS.status)
    w.join_all()
    w.play(5)
    w.loop.join()
    infos = []
    while (got := w.agents[1].try_recv(status)) is not None:
        infos.append(Status.decode(got[1]))
    assert [s.step for s in infos] == [1, 2, 3, 4, 5]
    assert all(None not in s.info.values() for s in infos)
    assert [r["step"] for r in w.reports if r["event"] == "progress"] == [1, 2, 3, 4, 5]
