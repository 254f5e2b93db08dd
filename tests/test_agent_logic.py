"""The agent process's loop logic, without Zenoh: a fake publisher records what it sends.

The real thing runs in tests/test_distributed.py; this pins the lockstep waiting rule."""

from __future__ import annotations

import time

from agent.node import AgentNode, Contiguous, Inbox
from agent.protocol import BeaconMsg, CommandMsg, Keys, Sense
from world import scenario

from .conftest import TWO


class FakePub:
    def __init__(self):
        self.sent = []

    def put(self, payload):
        self.sent.append(payload)


def node(overrides=(), mode="lockstep"):
    sc = scenario.load(TWO, list(overrides))
    logs = []
    n = AgentNode(None, Keys("t"), 1, dict(sc.resolved), {"mode": mode}, logs.append)
    n.beacon_pub, n.cmd_pub = FakePub(), FakePub()
    return n, logs


def sense(k, z=(3.0, 0.0)):
    return Sense(1, k, k * 0.01, z, (0.0, 0.0)).encode()


def peer_beacon(k, z=(-3.0, 0.0)):
    return BeaconMsg(2, k, k, z, (0.0, 0.0)).encode()


def test_contiguous_and_inbox():
    c = Contiguous()
    for s in (0, 2, 3):
        c.add(s)
    assert c.upto == 0
    c.add(1)
    assert c.upto == 3 and not c.early
    box = Inbox()
    for due, item in ((5, "a"), (3, "b"), (5, "c"), (9, "d")):
        box.put(due, item)
    assert list(box.pop_due(5)) == ["b", "a", "c"] and list(box.pop_due(8)) == []


def test_lockstep_waits_for_the_beacon_due_now():
    n, _ = node()
    n.handle(("sense", "formation/t/sense/1", sense(0)))
    assert len(n.beacon_pub.sent) == 1 and n.cmd_pub.sent == []  # waits for agent 2's step 0
    n.handle(("beacon", "formation/t/beacon/2", peer_beacon(0)))
    assert len(n.cmd_pub.sent) == 1
    assert CommandMsg.decode(n.cmd_pub.sent[0]).step == 0


def test_with_peer_delay_it_waits_only_for_what_can_be_due():
    n, _ = node(["latency.peer.delay=0.03"])  # 3 steps
    for k in range(3):
        n.handle(("sense", "formation/t/sense/1", sense(k)))
        assert len(n.cmd_pub.sent) == k + 1  # nothing sent before step 0 can be due yet
    n.handle(("sense", "formation/t/sense/1", sense(3)))
    assert len(n.cmd_pub.sent) == 3  # beacon 0 of agent 2 is due at step 3: wait for it
    n.handle(("beacon", "formation/t/beacon/2", peer_beacon(0, z=(-2.0, 0.0))))
    assert len(n.cmd_pub.sent) == 4
    assert n.brain.heard[2][1].z == (-2.0, 0.0)  # delivered at step 3, used for step 3


def test_garbage_is_counted_and_ignored():
    n, logs = node()
    for payload in (b"", b"junk", BeaconMsg(3, 0, 0, (0, 0), (0, 0)).encode()):
        n.handle(("beacon", "formation/t/beacon/2", payload))
    n.handle(("beacon", "formation/t/beacon/x", peer_beacon(0)))
    n.handle(("sense", "formation/t/sense/1", b"FL\x01\x01"))
    assert n.malformed == 5 and len(logs) == 5
    assert n.heard_from[2].upto == -1 and n.step == -1


def test_realtime_does_not_wait():
    n, _ = node(mode="realtime")
    n.handle(("sense", "formation/t/sense/1", sense(0)))
    assert len(n.cmd_pub.sent) == 1


def _live_node():
    """An AgentNode declared on a real Zenoh session (a loopback peer, nothing else)."""
    from agent.bus import free_port, loopback, make_config, open_session

    session = open_session(make_config("peer", listen=[loopback(free_port())]))
    sc = scenario.load(TWO, [])
    n = AgentNode(session, Keys("wake"), 1, dict(sc.resolved), {"mode": "lockstep"},
                  lambda line: None)
    n.declare()
    return n, session


def test_a_control_event_wakes_the_main_thread_waiting_on_a_channel():
    """The main thread blocks in a Zenoh FIFO channel; the world's "error" status, which
    comes by a callback, must still end its wait (else an agent would hang when the world
    ends a run)."""
    import threading

    from agent.node import _Finished
    from agent.protocol import Status

    n, session = _live_node()
    outcome = []

    def wait():
        try:
            outcome.append(n._recv(n.sense_sub, n.keys.sense(1)))
        except _Finished as fin:
            outcome.append(fin.status)

    try:
        t = threading.Thread(target=wait, daemon=True)
        t.start()
        deadline = time.monotonic() + 5
        while n._blocked_on is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert n._blocked_on == n.keys.sense(1)
        n._on_sample("status")(_FakeSample(n.keys.status, Status("error", 3, {}).encode()))
        t.join(5)
        assert outcome == [1]
    finally:
        n.undeclare()
        session.close()


def test_an_empty_or_foreign_payload_is_data_not_a_wake_up():
    """Only this process's own wake-up payload is skipped; anything else on the channel is
    handed on as data (so garbage is still counted as malformed)."""
    import threading

    n, session = _live_node()
    try:
        for payload in (b"", b"wake:", n._wake + b"x"):
            session.put(n.keys.sense(1), payload)
        session.put(n.keys.sense(1), n._wake)
        session.put(n.keys.sense(1), sense(0))
        got = []

        def receive():
            for _ in range(4):
                got.append(n._recv(n.sense_sub, n.keys.sense(1))[1])

        t = threading.Thread(target=receive, daemon=True)  # a wrong filter would block
        t.start()
        t.join(5)
        assert got == [b"", b"wake:", n._wake + b"x", sense(0)]
    finally:
        n.undeclare()
        session.close()


def test_a_silent_world_ends_the_wait(monkeypatch):
    """If the world's liveliness token is not there (say its removal was never seen) and no
    data comes for SILENCE seconds, the agent stops waiting with an error."""
    import threading

    import agent.node as node_mod
    from agent.node import AgentError

    monkeypatch.setattr(node_mod, "SILENCE", 0.3)
    n, session = _live_node()
    n.step, n.world_alive = 3, False
    outcome = []

    def wait():
        try:
            outcome.append(n._recv(n.sense_sub, n.keys.sense(1)))
        except AgentError as exc:
            outcome.append(str(exc))

    try:
        threading.Thread(target=n._watch, daemon=True).start()
        t = threading.Thread(target=wait, daemon=True)
        t.start()
        t.join(5)
        assert outcome == ["the world left the run at step 3"]
    finally:
        n._stopped.set()
        n.undeclare()
        session.close()


class _FakeSample:
    def __init__(self, key, payload):
        import zenoh

        self.key_expr = key
        self.payload = zenoh.ZBytes(payload)
