"""The agent process's real loop (``AgentNode.run``) on the in-memory bus, with the test
playing the world and agent 2 of the two-agent scenario by hand.

The same loop on real Zenoh, in real processes, is in tests/test_distributed.py."""

from __future__ import annotations

import pytest

from agent.brain import Beacon, Known, make_brain
from agent.memory_bus import MemoryNetwork
from agent.node import AgentError, AgentNode, Timing
from agent.protocol import BeaconMsg, CommandMsg, Hello, Keys, Report, Sense, Status
from world import scenario

from .conftest import TWO
from .loops import Loop, expect, nothing, until

KEYS = Keys("t")
FAST = Timing(hello_period=0.01, start_wait=5.0, silence=0.3)


class Run:
    """Agent 1 of the two-agent scenario running its loop; the test is the world and agent 2."""

    def __init__(self, overrides=(), mode="lockstep", timing=FAST, world_token=True):
        self.sc = scenario.load(TWO, list(overrides))
        self.net = MemoryNetwork()
        self.world = self.net.bus("world")
        self.peer = self.net.bus("agent 2")
        if world_token:
            self.world.token(KEYS.world_alive)
        self.cmds = self.world.channel(KEYS.cmd("*"))
        self.reports = self.world.channel(KEYS.report("*"))
        self.beacons = self.peer.channel(KEYS.beacon(1))
        self.world.watch(KEYS.agent_ready("*"), "ready")
        self.logs: list[str] = []
        self.node = AgentNode(self.net.bus("agent 1"), KEYS, 1, self.sc.run_spec(), mode,
                              self.logs.append, timing)
        self.loop = Loop(self.node.run)

    def start(self) -> None:
        """Agent 2 says hello until agent 1 is ready."""
        def ready():
            self.peer.publisher(KEYS.hello(2)).put(Hello(2).encode())
            return any(e.tag == "ready" and e.data for e in self.world.events())

        until(ready, "agent 1 to declare itself ready")

    def sense(self, k: int, z=(3.0, 0.0), v=(0.0, 0.0)) -> None:
        self.world.publisher(KEYS.sense(1)).put(Sense(1, k, k * self.sc.dt, 0, z, v).encode())

    def beacon(self, k: int, z=(-3.0, 0.0), sensed=None) -> None:
        self.peer.publisher(KEYS.beacon(2)).put(
            BeaconMsg(2, k, k if sensed is None else sensed, 0, z, (0.0, 0.0)).encode())

    def command(self) -> CommandMsg:
        return CommandMsg.decode(expect(self.world, self.cmds)[1])

    def status(self, state: str, info=None) -> None:
        self.world.publisher(KEYS.status).put(Status(state, 0, info or {}).encode())


def test_lockstep_sends_its_beacon_and_waits_for_the_one_due_now():
    r = Run()
    r.start()
    r.sense(0)
    beacon = BeaconMsg.decode(expect(r.peer, r.beacons)[1])
    assert (beacon.agent, beacon.step, beacon.sensed_step, beacon.z) == (1, 0, 0, (3.0, 0.0))
    nothing(r.world, r.cmds)  # agent 2's beacon of step 0 can be due at step 0: it waits
    r.beacon(0)
    cmd = r.command()
    assert (cmd.agent, cmd.step) == (1, 0)
    r.status("done")
    assert r.loop.join() == 0


def test_with_peer_delay_it_waits_only_for_what_can_be_due_and_uses_it_then():
    r = Run(["latency.peer.delay=0.03"])  # 3 steps
    r.start()
    for k in range(3):  # nothing agent 2 sent can be due before step 3
        r.sense(k)
        assert r.command().step == k
    r.sense(3)
    nothing(r.world, r.cmds)  # beacon 0 of agent 2 is due at step 3: wait for it
    r.beacon(0, z=(-2.0, 0.0))
    got = r.command()
    # what agent 1 must have computed: its brain with beacon 0 delivered at step 3
    brain = make_brain(r.sc, 1)
    brain.sense(3, (3.0, 0.0), (0.0, 0.0))
    brain.hear(Beacon(2, 0, Known(0, (-2.0, 0.0), (0.0, 0.0))))
    want = brain.command()
    assert got.step == 3 and got.u == want.u and got.gamma == want.gamma
    r.status("done")
    assert r.loop.join() == 0
    report = Report.decode(expect(r.world, r.reports)[1])
    # 4 senses and commands, beacon 0 of agent 2, its own 4 beacons
    assert report == Report(1, 4, 4, ((2, 1),), 0, beacons_sent=4)


def test_realtime_does_not_wait_for_beacons():
    r = Run(mode="realtime")
    r.start()
    r.sense(0)
    assert r.command().step == 0
    r.status("done")
    assert r.loop.join() == 0


@pytest.mark.parametrize("mode, malformed", [("sensor", 6), ("beacons", 7)])
def test_malformed_messages_are_counted_and_change_nothing(mode, malformed):
    r = Run([f"sensing.mode={mode}"])
    r.start()
    hello, beacon = r.peer.publisher(KEYS.hello(2)), r.peer.publisher(KEYS.beacon(2))
    for payload in (b"", b"junk", BeaconMsg(3, 0, 0, 0, (9.0, 9.0), (0.0, 0.0)).encode()):
        beacon.put(payload)  # garbage, and a beacon that does not match its key
    hello.put(b"FL\x01\x02")
    # not an agent's key: heard on beacon/* in beacons mode, not subscribed to in sensor mode
    r.peer.publisher(KEYS.beacon("x")).put(b"junk")
    r.world.publisher(KEYS.sense(1)).put(b"FL\x01\x01")
    r.world.publisher(KEYS.status).put(b"FL\x01\x05{")
    r.sense(0)
    r.beacon(0)
    cmd = r.command()
    clean = make_brain(r.sc, 1)
    clean.sense(0, (3.0, 0.0), (0.0, 0.0))
    clean.hear(Beacon(2, 0, Known(0, (-3.0, 0.0), (0.0, 0.0))))
    assert cmd.u == clean.command().u
    r.status("done")
    assert r.loop.join() == 0
    assert r.node.malformed == malformed
    assert len(r.logs) == 5  # the first five are reported, the rest counted


def test_the_world_ending_the_run_with_an_error_ends_the_agent_with_status_1():
    r = Run()
    r.start()
    r.status("error", {"error": "agent 2 left"})
    assert r.loop.join() == 1
    assert any("agent 2 left" in line for line in r.logs)


def test_a_world_that_leaves_mid_run_is_an_error():
    r = Run()
    r.start()
    r.sense(0)
    r.beacon(0)
    r.command()
    r.world.close()  # its token goes, as when the process dies
    with pytest.raises(AgentError, match="the world left the run at step 0"):
        r.loop.join()


def test_a_silent_world_whose_token_was_never_seen_ends_the_wait():
    r = Run(world_token=False)
    r.start()
    r.sense(0)
    r.beacon(0)
    r.command()
    with pytest.raises(AgentError, match="the world left the run at step 0"):
        r.loop.join()  # after Timing.silence (0.3 s) with no data


def test_a_peer_that_never_says_hello_is_named():
    r = Run(timing=Timing(hello_period=0.01, start_wait=0.3, silence=0.3))
    with pytest.raises(AgentError, match="never heard agents 2"):
        r.loop.join()


def test_an_id_the_scenario_does_not_have_is_refused():
    sc = scenario.load(TWO)
    with pytest.raises(AgentError, match="has no agent 7; its ids are 1, 2"):
        AgentNode(MemoryNetwork().bus(), KEYS, 7, sc.run_spec(), "lockstep", print)
