"""The agent process: a thin loop around ``AgentBrain`` that speaks Zenoh.

It needs only the run id, its own id and where to connect. It fetches the scenario from the
world (a Zenoh query), discovers its peers from their liveliness tokens, confirms that its
links work (a hello from every peer), and then, for every step the world announces by
sending it its own state, sends its beacon and its command.

Latency is emulated here, on reception: every message carries its send step, and
``world.latency`` tells at which step it is delivered, or that it is lost. In lockstep the
agent waits until every beacon that can be due at the current step has physically arrived,
so what it computes does not depend on scheduling.
"""

from __future__ import annotations

import heapq
import itertools
import os
import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh
from zenoh import CongestionControl, Locality
from zenoh.handlers import FifoChannel

from agent import protocol
from agent.brain import AgentBrain, Beacon, Known
from agent.bus import open_session, undeclare_all
from agent.protocol import BeaconMsg, CommandMsg, Hello, Keys, ProtocolError, Sense, Status
from world.latency import WORLD, LatencyModel

HELLO_PERIOD = 0.05  # [s] between hellos while waiting for the run to start
START_POLL = 0.005  # [s] between looks at the sense channel before the run starts
# Room in each data channel. When one is full, Zenoh's receiving thread waits, and what
# comes behind on the link with it (the next sense, say). The loop empties the beacon channel
# every step, so it holds about two steps of beacons, 2 (N - 1); the rest is room for garbage
# from outside.
CHANNEL_CAPACITY = 1 << 16
# With no data for this long and the world's token gone (or never seen), the world has left.
SILENCE = 5.0  # [s]


class _Finished(Exception):
    """The run is over for this agent, with this exit status."""

    def __init__(self, status: int) -> None:
        self.status = status


class AgentError(RuntimeError):
    """The agent cannot go on; str() is one line for its stderr."""


@dataclass
class Contiguous:
    """The highest step s such that every message with steps 0..s has arrived."""

    upto: int = -1
    early: set[int] = field(default_factory=set)

    def add(self, step: int) -> None:
        if step <= self.upto:
            return
        self.early.add(step)
        while self.upto + 1 in self.early:
            self.upto += 1
            self.early.discard(self.upto)


class Inbox:
    """Messages waiting for their delivery step (a heap ordered by that step)."""

    def __init__(self) -> None:
        self._heap: list = []
        self._seq = itertools.count()

    def put(self, due: int, item) -> None:
        heapq.heappush(self._heap, (due, next(self._seq), item))

    def pop_due(self, step: int):
        while self._heap and self._heap[0][0] <= step:
            yield heapq.heappop(self._heap)[2]


def fetch_params(session: zenoh.Session, keys: Keys, wait: float) -> tuple[dict, dict]:
    """Ask the world for the run's scenario, retrying until it answers or ``wait`` ends."""
    deadline = time.monotonic() + wait
    last_error = "no world answered"
    while time.monotonic() < deadline:
        for reply in session.get(keys.params, timeout=1.0):
            if reply.ok is None:
                last_error = f"the world answered with an error: {reply.err}"
                continue
            try:
                return protocol.decode_params(reply.ok.payload.to_bytes())
            except ProtocolError as exc:
                last_error = str(exc)
        time.sleep(0.1)
    raise AgentError(f"{last_error} on {keys.params} within {wait:g} s; is the world of run "
                     f"'{keys.run}' running and reachable?")


class AgentNode:
    def __init__(self, session: zenoh.Session, keys: Keys, agent_id: int, scenario_data: dict,
                 run_info: dict, log: Callable[[str], None]) -> None:
        from world import scenario as scenario_mod
        from world.simulator import make_brain

        try:
            sc = scenario_mod.from_dict(scenario_data, where="scenario from the world")
        except scenario_mod.ScenarioError as exc:
            raise AgentError(str(exc)) from None
        if agent_id not in sc.ids:
            raise AgentError(f"--id {agent_id}: the scenario of run '{keys.run}' has no agent "
                             f"{agent_id}; its ids are {', '.join(map(str, sc.ids))}")
        self.session, self.keys, self.id, self.log = session, keys, agent_id, log
        self.sc = sc
        self.mode: str = run_info.get("mode", "lockstep")
        self.dt = sc.dt
        self.lat: LatencyModel = sc.latency
        self.brain: AgentBrain = make_brain(sc, agent_id)
        self.peers = self.brain.peers
        self.min_peer_delay = {j: self.lat.min_delay_steps("peer", j, agent_id, sc.dt)
                               for j in self.peers}
        self.events: queue.Queue = queue.Queue()
        self.heard_from = {j: Contiguous() for j in self.peers}
        self.hello_from: set[int] = set()
        self.alive: set[int] = set()
        self.senses = Inbox()
        self.beacons = Inbox()
        self.step = -1
        self.waiting: int | None = None  # the step whose command is still to be sent
        self.missing: set[int] = set()  # lockstep: peers whose beacon for it is awaited
        self.malformed = 0
        self.world_alive = False
        self.declared: list = []
        self._blocked_on: str | None = None  # the key to wake the main thread on, if it waits
        # A wake-up is a session-local sample with this payload: no message of the protocol
        # looks like it, and no other process can know it.
        self._wake = b"wake:" + os.urandom(16)
        self._stopped = threading.Event()

    # --- Zenoh ---------------------------------------------------------------------------
    #
    # Data (the own sense, the peers' beacons) goes into two Zenoh FIFO channels that the main
    # thread reads itself: the receiving Zenoh thread hands a sample straight to it. With a
    # callback per subscriber, zenoh-python hands it first to a Python thread of its own and
    # the callback then to the main thread, which made ten-agent lockstep runs 1.2x slower
    # (measured; docs/performance.md). The rare control events (hellos, status, liveliness)
    # come by callbacks into a queue; one that arrives while the main thread waits on a
    # channel wakes it with a session-local sample only this process can recognise.

    def _on_sample(self, tag: str):
        def handler(sample: zenoh.Sample) -> None:
            self._control((tag, str(sample.key_expr), sample.payload.to_bytes()))
        return handler

    def _on_live(self, tag: str):
        def handler(sample: zenoh.Sample) -> None:
            self._control((tag, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))
        return handler

    def _control(self, event: tuple) -> None:
        self.events.put(event)
        self._wake_if_waiting()

    def _wake_if_waiting(self) -> None:
        key = self._blocked_on  # read once: the main thread may change it meanwhile
        if key is not None:
            try:
                self.session.put(key, self._wake, allowed_destination=Locality.SESSION_LOCAL)
            except Exception:  # the session is closing: nobody waits any more
                pass

    def _watch(self) -> None:
        """Wake the main thread now and then while it waits, so that it notices a silent
        world (whose liveliness token it may never have seen go)."""
        while not self._stopped.wait(SILENCE / 4):
            self._wake_if_waiting()

    def declare(self) -> None:
        k, s = self.keys, self.session
        d = self.declared
        self.sense_sub = s.declare_subscriber(k.sense(self.id), FifoChannel(CHANNEL_CAPACITY))
        self.beacon_sub = s.declare_subscriber(k.beacon("*"), FifoChannel(CHANNEL_CAPACITY))
        d += [self.sense_sub, self.beacon_sub]
        d.append(s.declare_subscriber(k.hello("*"), self._on_sample("hello")))
        d.append(s.declare_subscriber(k.status, self._on_sample("status")))
        d.append(s.liveliness().declare_subscriber(k.world_alive, self._on_live("world"),
                                                   history=True))
        d.append(s.liveliness().declare_subscriber(k.agent_alive("*"), self._on_live("peer"),
                                                   history=True))
        # Beacons are not express: the world can then batch the ones it forwards to each agent,
        # which made ten-agent lockstep runs 1.5-1.8x faster (measured; docs/performance.md).
        # BLOCK, not zenoh's default DROP: a lockstep run waits for every message it sends.
        # REMOTE: our own beacon is of no use to us; it would only cost a delivery each step.
        self.beacon_pub = s.declare_publisher(k.beacon(self.id), express=False,
                                               congestion_control=CongestionControl.BLOCK,
                                               allowed_destination=Locality.REMOTE)
        self.cmd_pub = s.declare_publisher(k.cmd(self.id), express=True,
                                           congestion_control=CongestionControl.BLOCK)
        self.hello_pub = s.declare_publisher(k.hello(self.id))
        d += [self.beacon_pub, self.cmd_pub, self.hello_pub]
        # Presence: declared only now that every subscription is in place.
        d.append(s.liveliness().declare_token(k.agent_alive(self.id)))

    def undeclare(self) -> None:
        undeclare_all(self.declared)

    # --- the loop -----------------------------------------------------------------------------

    def run(self, start_wait: float) -> int:
        self.declare()
        threading.Thread(target=self._watch, name="agent-watch", daemon=True).start()
        try:
            data = self._start(start_wait)
            lockstep = self.mode == "lockstep"
            while True:
                if not lockstep:  # realtime: act on the newest step
                    data = self._newest_sense(data)
                # What has arrived by now: in realtime, all that can be used; in lockstep,
                # beacons of later steps, read now so that the channel never fills up.
                while (beacon := self._try_recv(self.beacon_sub)) is not None:
                    self.on_beacon(*beacon)
                self.on_sense(data)
                while self.waiting is not None:  # lockstep: the beacons that may be due
                    self.on_beacon(*self._recv(self.beacon_sub, self.keys.beacon(self.id)))
                data = self._recv(self.sense_sub, self.keys.sense(self.id))[1]
        except _Finished as fin:
            return fin.status
        finally:
            self._stopped.set()

    def _start(self, start_wait: float) -> bytes:
        """Say hello until every peer has said it back, declare readiness, and return the
        world's first sense. Hellos go on until then, for peers that join later."""
        ready_token = None
        next_hello = 0.0
        deadline = time.monotonic() + start_wait
        while True:
            now = time.monotonic()
            if now >= next_hello:
                self.hello_pub.put(Hello(self.id).encode())
                next_hello = now + HELLO_PERIOD
            if ready_token is None and self.hello_from >= set(self.peers):
                ready_token = self.session.liveliness().declare_token(
                    self.keys.agent_ready(self.id))
                self.declared.append(ready_token)
            if now > deadline:
                missing = sorted(set(self.peers) - self.hello_from)
                raise AgentError(
                    f"the run did not start within {start_wait:g} s"
                    + (f"; never heard agents {', '.join(map(str, missing))}"
                       if missing else "; the world never sent step 0"))
            first = self._try_recv(self.sense_sub)
            if first is not None:
                return first[1]
            try:
                self._dispatch(self.events.get(timeout=START_POLL))
            except queue.Empty:
                pass

    def _try_recv(self, sub) -> tuple[str, bytes] | None:
        """The next data sample of ``sub`` as (key, payload), or None if there is none now."""
        while (sample := sub.try_recv()) is not None:
            data = sample.payload.to_bytes()
            if data != self._wake:
                return str(sample.key_expr), data
        return None

    def _recv(self, sub, wake_key: str) -> tuple[str, bytes]:
        """The next data sample of ``sub``, waiting for it; control events are handled
        first, and one that comes while we wait is sent a wake-up on ``wake_key``."""
        since = time.monotonic()
        while True:
            self._blocked_on = wake_key
            self._handle_control()  # after setting _blocked_on, so that no event is missed
            sample = sub.recv()
            self._blocked_on = None
            data = sample.payload.to_bytes()
            if data != self._wake:
                return str(sample.key_expr), data
            if (self.step >= 0 and not self.world_alive
                    and time.monotonic() - since >= SILENCE):
                raise AgentError(f"the world left the run at step {self.step}")

    def _handle_control(self) -> None:
        while True:
            try:
                event = self.events.get_nowait()
            except queue.Empty:
                return
            self._dispatch(event)

    def _dispatch(self, event: tuple) -> None:
        status = self.handle(event)
        if status is not None:
            raise _Finished(status)

    def handle(self, event: tuple) -> int | None:
        """One event (tag, key, data); an exit status when the run is over for this agent.
        The loop hands control events here and data to ``on_sense``/``on_beacon`` directly;
        the unit tests and the benchmark feed data events here too."""
        tag, key, data = event
        if tag == "sense":
            return self.on_sense(data)
        if tag == "beacon":
            self.on_beacon(key, data)
            return None
        if tag == "hello":
            self.on_hello(key, data)
            return None
        if tag == "peer":
            try:
                j = protocol.agent_of(key)
            except ProtocolError:
                return None
            (self.alive.add if data else self.alive.discard)(j)
            return None
        if tag == "world":
            self.world_alive = data
            if not data and self.step >= 0:
                if self.step == self.sc.steps - 1 and self.waiting is None:
                    return 0  # the world finished; its "done" may have been overtaken
                raise AgentError(f"the world left the run at step {self.step}")
            return None
        if tag == "status":
            try:
                st = Status.decode(data)
            except ProtocolError:
                self._malformed(key, "status")
                return None
            if st.state == "done":
                return 0
            if st.state == "error":
                self.log(f"agent {self.id}: the world ended the run: "
                         f"{st.info.get('error', '')}")
                return 1
        return None

    def _malformed(self, key: str, what: str) -> None:
        self.malformed += 1
        if self.malformed <= 5:
            self.log(f"agent {self.id}: ignored a malformed {what} on {key}")

    def on_hello(self, key: str, data: bytes) -> None:
        try:
            sender = protocol.agent_of(key)
            if Hello.decode(data).agent != sender:
                raise ProtocolError("hello from another agent's key")
        except ProtocolError:
            self._malformed(key, "hello")
            return
        if sender in self.heard_from:
            self.hello_from.add(sender)

    def on_beacon(self, key: str, data: bytes) -> None:
        try:
            sender = protocol.agent_of(key)
            msg = BeaconMsg.decode(data)
            if msg.agent != sender or msg.step < 0:
                raise ProtocolError("beacon does not match its key")
        except ProtocolError:
            self._malformed(key, "beacon")
            return
        if sender == self.id or sender not in self.heard_from:
            return  # our own beacon, or an agent the scenario does not name
        self.heard_from[sender].add(msg.step)
        due = self.lat.delivery("peer", sender, self.id, msg.step, self.dt)
        if due is not None:
            beacon = Beacon(sender, msg.step, Known(msg.sensed_step, msg.z, msg.v))
            if due <= self.step and self.mode == "realtime":
                self.brain.hear(beacon)
            else:
                self.beacons.put(due, beacon)
        if self.waiting is not None and sender in self.missing:
            if self.heard_from[sender].upto >= self.waiting - self.min_peer_delay[sender]:
                self.missing.discard(sender)
                self._try_finish()

    def on_sense(self, data: bytes) -> int | None:
        try:
            msg = Sense.decode(data)
            if msg.agent != self.id:
                raise ProtocolError("sense for another agent")
        except ProtocolError:
            self._malformed(self.keys.sense(self.id), "sense")
            return None
        if msg.step <= self.step:
            return None  # a duplicate or an old step
        k = msg.step
        due = self.lat.delivery("sense", WORLD, self.id, k, self.dt)
        if due is not None:
            self.senses.put(due, (k, msg.z, msg.v))
        self.step = k
        for stamp, z, v in self.senses.pop_due(k):
            self.brain.sense(stamp, z, v)
        b = self.brain.beacon(k)
        self.beacon_pub.put(BeaconMsg(self.id, k, b.sensed.stamp, b.sensed.z,
                                      b.sensed.v).encode())
        self.waiting = k
        if self.mode == "lockstep":  # peers whose beacon that may be due now is not in yet
            self.missing = {j for j in self.peers
                            if self.heard_from[j].upto < k - self.min_peer_delay[j]}
        self._try_finish()
        return None

    def _newest_sense(self, data: bytes) -> bytes:
        """Realtime: of ``data`` and the senses queued behind it, the one of the newest step;
        the older ones are stale."""
        newest, best = data, self._sense_step(data)
        while (item := self._try_recv(self.sense_sub)) is not None:
            step = self._sense_step(item[1])
            if step is None:
                self._malformed(item[0], "sense")
            elif best is None or step > best:
                newest, best = item[1], step
        return newest

    @staticmethod
    def _sense_step(data: bytes) -> int | None:
        try:
            return Sense.decode(data).step
        except ProtocolError:
            return None

    def _try_finish(self) -> None:
        k = self.waiting
        if k is None:
            return
        if self.missing:
            return  # lockstep: a beacon that may be due now has not arrived yet
        for beacon in self.beacons.pop_due(k):
            self.brain.hear(beacon)
        cmd = self.brain.command()
        active = tuple(j for j, on in zip(self.peers, cmd.active, strict=True) if on)
        self.cmd_pub.put(CommandMsg(self.id, k, cmd.u, cmd.gamma, cmd.beta, cmd.amax_active,
                                    active).encode())
        self.waiting = None


def run_agent(run: str, agent_id: int, conf: zenoh.Config, *, wait: float = 30.0,
              log: Callable[[str], None] | None = None) -> int:
    """Open a session, join run ``run`` as agent ``agent_id`` and take part until it ends."""
    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    keys = Keys(run)
    session = open_session(conf, wait)
    node = None
    try:
        scenario_data, run_info = fetch_params(session, keys, wait)
        node = AgentNode(session, keys, agent_id, scenario_data, run_info, log)
        return node.run(start_wait=max(wait, 60.0))
    finally:
        if node is not None:
            node.undeclare()
        session.close()
