"""The agent process's loop: a thin loop around ``AgentBrain`` that talks to a ``Bus``.

It needs only its bus, the run's spec (``agent.discovery.fetch_params``), its own id and the
run's mode. It hears the beacons of its in-neighbours N_i in sensor mode (the formation graph
is the communication; the world's range sensor supplies what to avoid) and of every agent in
beacons mode. It confirms that those links work (a hello from every agent it hears),
declares itself ready, and then, for every step the world announces by sending it its own
state, sends its beacon and its command. When the run is over it reports what it received
(``Report``), counted where it received it.

Latency is emulated here, on reception: every message carries its send step, and
``agent.latency`` tells at which step it is delivered, or that it is lost. In lockstep the
agent waits until every beacon that can be due at the current step has physically arrived,
so what it computes does not depend on scheduling. In realtime it acts on the newest step it
has been sent and waits for nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from agent import lifeline
from agent.brain import AgentBrain, Beacon, Known, make_brain
from agent.bus import Bus, Event
from agent.delays import DelayBook, now_ns
from agent.delivery import Contiguous, Inbox
from agent.errors import FormationError
from agent.latency import WORLD
from agent.protocol import (
    BeaconMsg,
    CommandMsg,
    Hello,
    Keys,
    ProtocolError,
    Report,
    Sense,
    Status,
    Window,
)
from agent.sensing import SENSOR
from agent.spec import RunSpec


@dataclass(frozen=True)
class Timing:
    hello_period: float = 0.05  # [s] between hellos while waiting for the run to start
    report_period: float = 1.0  # [s] between reports of what arrived, in realtime runs
    start_wait: float = 60.0  # [s] for the run to start once the agent is declared
    # With no data for this long and the world's token gone (or never seen), the world has
    # left the run.
    silence: float = 5.0  # [s]


class AgentError(FormationError, RuntimeError):
    """The agent cannot go on; str() is one line for its stderr."""


class _Finished(Exception):
    """The run is over for this agent, with this exit status."""

    def __init__(self, status: int) -> None:
        self.status = status


class AgentNode:
    def __init__(self, bus: Bus, keys: Keys, agent_id: int, spec: RunSpec, mode: str,
                 log: Callable[[str], None], timing: Timing = Timing(),
                 clock: str = "monotonic", shared: bool = False) -> None:
        if agent_id not in spec.ids:
            raise AgentError(f"--id {agent_id}: the scenario of run '{keys.run}' has no agent "
                             f"{agent_id}; its ids are {', '.join(map(str, spec.ids))}")
        self.bus, self.keys, self.id, self.log = bus, keys, agent_id, log
        self.spec, self.mode, self.timing = spec, mode, timing
        self.dt = spec.dt
        self.lat = spec.latency
        self.brain: AgentBrain = make_brain(spec, agent_id)
        self.peers = self.brain.peers
        self.min_peer_delay = {j: self.lat.min_delay_steps("peer", j, agent_id, spec.dt)
                               for j in self.peers}
        self.heard_from = {j: Contiguous() for j in self.peers}
        self.beacons_from = {j: 0 for j in self.peers}  # beacons received, by sender
        self.senses_received = 0
        self.computed = 0  # steps it sent a command (and a beacon) for
        self.delays = DelayBook(clock)  # real delays of what arrives (agent/delays.py)
        self.clock = clock
        self.next_report = 0.0
        self.hello_from: set[int] = set()
        self.senses = Inbox()
        self.beacons = Inbox()
        self.step = -1
        self.waiting: int | None = None  # the step whose command is still to be sent
        self.missing: set[int] = set()  # lockstep: peers whose beacon for it is awaited
        self.malformed = 0
        self.world_alive = False
        self.window = Window.of(spec, keys.run)  # what a message of this run may say
        # shared: other agents of this process's session (agent/host.py) may hear our beacon,
        # which must then be delivered in the session too; in beacons mode it comes back to us
        self.shared = shared
        self.echo = keys.beacon(agent_id) if shared else None
        self.status_memo: dict | None = None  # shared by a host's agents (agent/host.py)

    def declare(self) -> None:
        k, bus = self.keys, self.bus
        self.sense_ch = bus.channel(k.sense(self.id))
        if self.spec.sensing.mode == SENSOR:
            # exact keys: the world then routes to this agent the beacons of N_i only
            self.beacon_chs = {j: bus.channel(k.beacon(j)) for j in self.peers}
            for j in self.peers:
                bus.listen(k.hello(j), "hello")
        else:
            channel = bus.channel(k.beacon("*"))
            self.beacon_chs = {j: channel for j in self.peers}
            bus.listen(k.hello("*"), "hello")
        self.channels = list({id(c): c for c in self.beacon_chs.values()}.values())
        bus.listen(k.status, "status")
        bus.watch(k.world_alive, "world")
        # In lockstep beacons are not express: the world can then batch the ones it forwards to
        # each agent, which made ten-agent lockstep runs 1.5-1.8x faster (measured;
        # docs/performance.md). In realtime, what matters is how soon a beacon arrives.
        # remote_only: our own beacon is of no use to us; it would only cost a delivery. In a
        # host, agents of the same session may hear it: they get it from the session.
        self.beacon_pub = bus.publisher(k.beacon(self.id), remote_only=not self.shared,
                                        express=self.mode == "realtime")
        self.cmd_pub = bus.publisher(k.cmd(self.id), express=True)
        self.hello_pub = bus.publisher(k.hello(self.id))
        self.report_pub = bus.publisher(k.report(self.id))
        # Presence: declared only now that every subscription is in place.
        bus.token(k.agent_alive(self.id))

    # --- the loop -----------------------------------------------------------------------------

    def run(self) -> int:
        """Take part in the run until it ends; the exit status (0: the run completed)."""
        self.declare()
        try:
            data = self._start()
            lockstep = self.mode == "lockstep"
            while True:
                if not lockstep:  # realtime: act on the newest step
                    data = self._newest_sense(data)
                # What has arrived by now: in realtime, all that can be used; in lockstep,
                # beacons of later steps, read now so that no channel fills up.
                for channel in self.channels:
                    while (beacon := self.bus.try_recv(channel)) is not None:
                        self.on_beacon(*beacon)
                self.on_sense(data)
                while self.waiting is not None:  # lockstep: the beacons that may be due
                    self.on_beacon(*self._recv(self.beacon_chs[min(self.missing)]))
                data = self._recv(self.sense_ch)[1]
        except _Finished as fin:
            self.report_pub.put(self.report().encode())
            return fin.status

    def _start(self) -> bytes:
        """Say hello until every peer has said it back, declare readiness, and return the
        world's first sense. Hellos go on until then, for peers that join later."""
        ready = False
        next_hello = 0.0
        deadline = time.monotonic() + self.timing.start_wait
        while True:
            now = time.monotonic()
            if now >= next_hello:
                self.hello_pub.put(Hello(self.id).encode())
                next_hello = now + self.timing.hello_period
            if not ready and self.hello_from >= set(self.peers):
                self.bus.token(self.keys.agent_ready(self.id))
                ready = True
            if now > deadline:
                missing = sorted(set(self.peers) - self.hello_from)
                raise AgentError(
                    f"the run did not start within {self.timing.start_wait:g} s"
                    + (f"; never heard agents {', '.join(map(str, missing))}"
                       if missing else "; the world never sent step 0"))
            got = self.bus.recv(self.sense_ch, timeout=max(next_hello - time.monotonic(), 0.0))
            if got is not None:
                return got[1]
            self._handle_events()

    def _recv(self, channel) -> tuple[str, bytes]:
        """The next sample of ``channel``, waiting for it; control events are handled
        meanwhile."""
        since = time.monotonic()
        while True:
            self._handle_events()
            got = self.bus.recv(channel, timeout=self.timing.silence)
            if got is not None:
                return got
            if (self.step >= 0 and not self.world_alive
                    and time.monotonic() - since >= self.timing.silence):
                raise AgentError(self._gone())

    def _gone(self) -> str:
        """Why the world is out of reach, as truthfully as this agent can tell."""
        if lifeline.resumed_within(self.timing.silence * 4):
            return (f"this agent was stopped (SIGSTOP or Ctrl-Z) and continued at step "
                    f"{self.step}; meanwhile its link to the world expired, so it has left the "
                    "run (the world counts it as gone and goes on if it is a realtime run)")
        return f"the world left the run at step {self.step}"

    def _handle_events(self) -> None:
        for event in self.bus.events():
            status = self.on_event(event)
            if status is not None:
                raise _Finished(status)

    def on_event(self, event: Event) -> int | None:
        """A control event; an exit status when the run is over for this agent."""
        if event.tag == "hello":
            self.on_hello(event.key, event.data)
        elif event.tag == "world":
            self.world_alive = bool(event.data)
            if not event.data and self.step >= 0:
                if self.step == self.spec.steps - 1 and self.waiting is None:
                    return 0  # the world finished; its "done" may have been overtaken
                raise AgentError(self._gone())
        elif event.tag == "status":
            st = self._status(event.key, event.data)
            if st is None:
                self._malformed(event.key, "status")
                return None
            if st.state == "done":
                return 0
            if st.state == "error":
                self.log(f"agent {self.id}: the world ended the run: "
                         f"{st.info.get('error', '')}")
                return 1
        return None

    def _status(self, key: str, data: bytes) -> Status | None:
        """A status, decoded once for all the agents of a host (``status_memo``: the world's
        "done" carries every link's delays, which 50 agents decoding each cost seconds)."""
        memo = self.status_memo
        if memo is not None and (st := memo.get((key, data))) is not None:
            return st
        try:
            st = self._receive(key, data, Status)
        except ProtocolError:
            return None
        if memo is not None:
            memo.clear()  # the newest only: a host's agents get the same statuses together
            memo[(key, data)] = st
        return st

    def report(self, final: bool = True) -> Report:
        """What this agent received, sent and measured, for the world's summary and the log."""
        return Report(self.id, self.computed, self.senses_received,
                      tuple(sorted(self.beacons_from.items())), self.malformed,
                      tuple(self.delays.to_json()), self.computed, final)

    def _report_now_and_then(self) -> None:
        """Realtime: what has arrived so far, every ``report_period`` (the log plots it)."""
        now = time.monotonic()
        if now >= self.next_report:
            self.next_report = now + self.timing.report_period
            self.report_pub.put(self.report(final=False).encode())

    def _receive(self, key: str, data: bytes, kind: type):
        """``Window.receive``, for a message of ``kind`` (the key of each channel says)."""
        msg = self.window.receive(key, data)
        if not isinstance(msg, kind):
            raise ProtocolError(f"a {msg.NAME} where a {kind.NAME} goes", "key")
        return msg

    def _malformed(self, key: str, what: str) -> None:
        self.malformed += 1
        if self.malformed <= 5:
            self.log(f"agent {self.id}: ignored a malformed {what} on {key}")

    # --- messages -------------------------------------------------------------------------

    def on_hello(self, key: str, data: bytes) -> None:
        try:
            sender = self._receive(key, data, Hello).agent
        except ProtocolError:
            self._malformed(key, "hello")
            return
        if sender in self.heard_from:
            self.hello_from.add(sender)

    def on_beacon(self, key: str, data: bytes) -> None:
        if key == self.echo:
            return  # our own, delivered in our host's session (beacons mode): not a peer's
        try:
            msg = self._receive(key, data, BeaconMsg)
            sender = msg.agent
        except ProtocolError:
            self._malformed(key, "beacon")
            return
        if sender not in self.heard_from:
            self._malformed(key, "beacon")  # an agent this one does not hear
            return
        if self.mode == "lockstep":  # (realtime senders skip steps: the gaps would pile up)
            self.heard_from[sender].add(msg.step)
        self.beacons_from[sender] += 1
        due = self.lat.delivery("peer", sender, self.id, msg.step, self.dt)
        # late: it comes after the step it was due at had been computed
        self.delays.arrived("peer", sender, msg.sent_ns, late=due is not None and (
            due < self.step or (due == self.step and self.waiting is None)))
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

    def on_sense(self, data: bytes) -> None:
        try:
            msg = self._receive(self.keys.sense(self.id), data, Sense)
        except ProtocolError:
            self._malformed(self.keys.sense(self.id), "sense")
            return
        self.senses_received += 1
        self.delays.arrived("sense", WORLD, msg.sent_ns, late=msg.step <= self.step)
        if msg.step <= self.step:
            return  # a duplicate or an old step
        k = msg.step
        due = self.lat.delivery("sense", WORLD, self.id, k, self.dt)
        if due is not None:
            self.senses.put(due, (k, msg.z, msg.v, msg.sensed))
        self.step = k
        for stamp, z, v, sensed in self.senses.pop_due(k):
            self.brain.sense(stamp, z, v, sensed)
        b = self.brain.beacon(k)
        self.beacon_pub.put(BeaconMsg(self.id, k, b.sensed.stamp, now_ns(self.clock),
                                      b.sensed.z, b.sensed.v).encode())
        self.waiting = k
        if self.mode == "lockstep":  # peers whose beacon that may be due now is not in yet
            self.missing = {j for j in self.peers
                            if self.heard_from[j].upto < k - self.min_peer_delay[j]}
        self._try_finish()

    def _newest_sense(self, data: bytes) -> bytes:
        """Realtime: of ``data`` and the senses queued behind it, the one of the newest step
        within the run; the older ones are stale (what cannot be a sense of the run is passed
        on, to be counted as malformed)."""
        newest, best = data, self._sense_step(data)
        while (item := self.bus.try_recv(self.sense_ch)) is not None:
            step = self._sense_step(item[1])
            if step is None:
                self._malformed(item[0], "sense")
            elif best is None or step > best:
                if best is None:
                    self._malformed(self.sense_ch.key, "sense")  # the first one was not
                else:
                    self._stale(newest)
                newest, best = item[1], step
            else:
                self._stale(item[1])
        self._report_now_and_then()
        return newest

    def _stale(self, data: bytes) -> None:
        """A sense passed over for a newer one: it arrived too late to be acted on."""
        try:
            msg = self._receive(self.keys.sense(self.id), data, Sense)
        except ProtocolError:
            return
        self.senses_received += 1
        self.delays.arrived("sense", WORLD, msg.sent_ns, late=True)

    def _sense_step(self, data: bytes) -> int | None:
        """The step of a sense of this run; None for what is not one."""
        try:
            return self._receive(self.keys.sense(self.id), data, Sense).step
        except ProtocolError:
            return None

    def _try_finish(self) -> None:
        k = self.waiting
        if k is None or self.missing:
            return  # nothing to do, or (lockstep) a beacon that may be due has not arrived
        for beacon in self.beacons.pop_due(k):
            self.brain.hear(beacon)
        brain = self.brain
        cmd = brain.command()
        # realtime: which beacons this command used, so the run's fates can be replayed
        heard = tuple((j, brain.heard[j][0]) for j in brain.peers) \
            if self.mode == "realtime" else ()
        self.cmd_pub.put(CommandMsg(self.id, k, now_ns(self.clock), cmd.u, cmd.gamma,
                                    cmd.beta, cmd.amax_active, brain.active_ids(cmd),
                                    brain.own.stamp, heard).encode())
        self.computed += 1
        self.waiting = None
