"""What a message of one run may say: its window, and the one validation every receiver
makes.

``Window`` holds what a run allows (its agents, its steps, dt, the a_max bound of its law,
its key prefix). ``Window.receive(key, payload)`` is the one decoder of a payload that came
on ``key``: the key names the kind and the sender, the payload is refused beyond the largest
such message the run can send, then decoded by its kind (agent/protocol/messages.py and
reports.py: types, lengths, finite floats, JSON strict and bounded) and held to the run's
window (``admit``: the sender is the key's agent and one the run has, steps inside the run,
stamps no later than their step, ids of agents the run has, every float far from overflow,
u within the a_max bound when the law applies one). ``Window.logged(topic, schema, data)``
does the same for a message's JSON form in a log. What is refused raises ``ProtocolError``,
whose ``reason`` (base.REASONS) receivers count by; nothing else escapes.

The world, every agent, the recorder, ``formation view``, ``report``, ``replay`` and
``recover`` read messages only through here, so none of them can crash on what another would
drop (docs/protocol.md, "Validation").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from agent.delays import BINS
from agent.protocol import fields as F
from agent.protocol.base import ROOT, ProtocolError
from agent.protocol.messages import (
    BeaconMsg,
    CommandMsg,
    Hello,
    Message,
    Report,
    Sense,
    Status,
    WorldState,
    by_name,
)
from agent.spec import RunSpec

# Every float of a message is at most this in magnitude: then every norm, distance and sum
# the receivers compute of such values (x x + y y of differences, a formation error over
# thousands of neighbours) is finite. A run whose state goes beyond it has left physics.
MAX_ABS = 1e150

PER_AGENT: dict[str, type] = {"sense": Sense, "hello": Hello, "beacon": BeaconMsg,
                              "cmd": CommandMsg, "report": Report}
PER_RUN: dict[str, type] = {"state": WorldState, "status": Status}


@dataclass(frozen=True)
class Window:
    ids: tuple[int, ...]  # sorted, as a scenario's
    steps: int
    dt: float
    # (agent, the norm bound of its u) for each agent whose law applies one (its own law:
    # a heterogeneous team's agents may each have their a_max)
    a_max: tuple[tuple[int, float], ...] = ()
    run: str | None = None  # keys must be under formation/<run>/ (None: any run's)
    index: frozenset[int] = field(init=False, repr=False, compare=False)
    _keys: dict = field(init=False, repr=False, compare=False)  # the run's keys, once parsed
    _a_max: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "index", frozenset(self.ids))
        object.__setattr__(self, "_keys", {})
        object.__setattr__(self, "_a_max", dict(self.a_max))

    @classmethod
    def of(cls, spec: RunSpec, run: str | None = None) -> Window:
        laws = ((a, spec.control_of(a)) for a in spec.ids)
        return cls(tuple(spec.ids), spec.steps, spec.dt,
                   tuple((a, c.a_max) for a, c in laws if c.a_max_enabled), run)

    # --- sizes ----------------------------------------------------------------------------

    def limit(self, kind: type) -> int:
        """The most bytes a payload of ``kind`` can have in this run (header included)."""
        n = len(self.ids)
        if kind is Sense:
            return 4 + 62 + 20 * (n - 1)
        if kind is CommandMsg:
            return 4 + 81 + 16 * (n - 1)
        if kind is WorldState:
            return 4 + 18 + 60 * n
        if kind in (Hello, BeaconMsg):
            return 4 + (4 if kind is Hello else 60)
        # a status or a report: a delay entry per sender and channel, each with its
        # histogram, every number at its longest, an error text of escaped characters
        return (1 << 16) + (n + 3) * (256 + 48 * BINS) + 64 * n

    def json_limit(self, kind: type) -> int:
        """The most bytes of a message's JSON form in a log."""
        if kind in (Status, Report):
            return self.limit(kind)
        return 8 * self.limit(kind) + 1024

    # --- keys -----------------------------------------------------------------------------

    def key(self, key: str) -> tuple[type, int | None]:
        """The kind a payload on ``key`` must be, and the agent the key names (None for the
        run's own keys, state and status)."""
        known = self._keys.get(key)
        if known is None:
            known = self._parse(key)  # ProtocolError for what is not a key of the run
            if len(self._keys) < 8 * len(self.ids) + 16:  # each run has 5 n + 2 keys
                self._keys[key] = known
        return known

    def _parse(self, key: str) -> tuple[type, int | None]:
        parts = key.split("/")
        if len(parts) < 3 or parts[0] != ROOT or (self.run is not None and parts[1] != self.run):
            raise ProtocolError(f"key {F.shown(key)} is not one of the run's", "key")
        tail = parts[2:]
        if len(tail) == 1 and tail[0] in PER_RUN:
            return PER_RUN[tail[0]], None
        if len(tail) == 2 and tail[0] in PER_AGENT:
            i = tail[1]
            if not (i.isdecimal() and i.isascii() and str(int(i)) == i):
                raise ProtocolError(f"key {F.shown(key)} does not end in an agent id", "key")
            if int(i) not in self.index:
                raise ProtocolError(f"key {F.shown(key)}: the run has no agent {i}", "agent")
            return PER_AGENT[tail[0]], int(i)
        raise ProtocolError(f"key {F.shown(key)} is not one of the run's", "key")

    # --- the one way in -------------------------------------------------------------------

    def receive(self, key: str, payload: bytes) -> Message:
        """The message a payload that came on ``key`` is, held to the run's window."""
        kind, agent = self.key(key)
        limit = self.limit(kind)
        if len(payload) > limit:
            raise ProtocolError(f"{kind.NAME} of {len(payload)} bytes on {F.shown(key)}; "
                                f"this run's are at most {limit}", "size")
        msg = kind.decode(payload, limit) if kind in (Status, Report) else kind.decode(payload)
        return self.admit(msg, agent)

    def logged(self, topic: str, schema: str, data: bytes) -> Message:
        """A logged message (its JSON form on channel ``topic`` with schema ``schema``), held
        to the run's window as ``receive`` holds a payload."""
        kind, agent = self.key(topic)
        if by_name(schema) is not kind:
            raise ProtocolError(f"{F.shown(topic)}: schema {F.shown(schema)}, expected "
                                f"{kind.NAME}", "form")
        return self.admit(kind.from_json(F.loads(data, kind.NAME, self.json_limit(kind))),
                          agent)

    def admit(self, msg: Message, agent: int | None) -> Message:
        """``msg`` if it fits the run (sent by ``agent``, for the per-agent kinds)."""
        if agent is not None and getattr(msg, "agent", agent) != agent:
            raise ProtocolError(f"{msg.NAME} of agent {msg.agent} on agent {agent}'s key",
                                "agent")
        _CHECKS[type(msg)](self, msg)
        return msg

    # --- what each kind may say ---------------------------------------------------------

    def _step(self, step: int, what: str, last: bool = False) -> None:
        """A step of the run (``last``: or the one after its last, the final state's)."""
        if not 0 <= step < self.steps + last:
            raise ProtocolError(f"{what} of step {step}, outside the run's steps 0 to "
                                f"{self.steps - 1 + last}", "step")

    def _stamp(self, stamp: int, step: int, what: str, low: int = -1) -> None:
        if not low <= stamp <= step:
            raise ProtocolError(f"{what}: stamp {stamp} is not in [{low}, {step}]", "step")

    def _others(self, ids, me: int | None, what: str) -> None:
        seen: set[int] = set()
        for j in ids:
            if j == me or j not in self.index or j in seen:
                raise ProtocolError(f"{what}: agent {j} is not another agent of the run, "
                                    "once", "agent")
            seen.add(j)

    def _t(self, t: float, step: int, what: str) -> None:
        if t != step * self.dt:
            raise ProtocolError(f"{what}: t = {t!r} is not step x dt = {step * self.dt!r}",
                                "range")

    def _sense(self, m: Sense) -> None:
        self._step(m.step, "sense")
        self._t(m.t, m.step, "sense")
        _sent(m.sent_ns, "sense")
        ids = [j for j, _ in m.sensed]
        self._others(ids, m.agent, "sense")
        if ids != sorted(ids):
            raise ProtocolError("sense: readings not in the order of their ids", "form")
        _small((*m.z, *m.v, *(c for _, z in m.sensed for c in z)), "sense")

    def _hello(self, m: Hello) -> None:
        pass  # its one field is its sender: the key's agent (admit), one of the run's (key)

    def _beacon(self, m: BeaconMsg) -> None:
        self._step(m.step, "beacon")
        self._stamp(m.sensed_step, m.step, "beacon")
        _sent(m.sent_ns, "beacon")
        _small((*m.z, *m.v), "beacon")

    def _command(self, m: CommandMsg) -> None:
        self._step(m.step, "command")
        self._stamp(m.sense_stamp, m.step, "command")
        _sent(m.sent_ns, "command")
        self._others(m.active, m.agent, "command.active")
        self._others([j for j, _ in m.heard], m.agent, "command.heard")
        for _, s in m.heard:
            self._stamp(s, m.step, "command.heard")
        _small((*m.u, *m.gamma, *m.beta), "command")
        bound = self._a_max.get(m.agent)
        if bound is not None and math.sqrt(m.u[0] * m.u[0] + m.u[1] * m.u[1]) > bound:
            # the norm as agent/control.py bounds it: an honest command is never above
            raise ProtocolError(f"command: ||u|| above agent {m.agent}'s a_max = {bound:g}",
                                "range")

    def _state(self, m: WorldState) -> None:
        self._step(m.step, "state", last=True)
        self._t(m.t, m.step, "state")
        if tuple(a.id for a in m.agents) != self.ids:
            raise ProtocolError("state: not the run's agents, in the order of their ids",
                                "agent")
        for a in m.agents:
            self._stamp(a.held, m.step, "state.held", low=-2)
            _small((*a.z, *a.v, *a.u), "state")

    def _status(self, m: Status) -> None:
        self._step(m.step, "status", last=True)
        self._senders(m.info.get("delays", ()), "status")

    def _report(self, m: Report) -> None:
        self._others([j for j, _ in m.beacons], m.agent, "report.beacons")
        self._senders(m.delays, "report")

    def _senders(self, entries, what: str) -> None:
        for e in entries:
            if e["from"] != -1 and e["from"] not in self.index:
                raise ProtocolError(f"{what}: delays from agent {e['from']}, not of the run",
                                    "agent")


_CHECKS = {Sense: Window._sense, Hello: Window._hello, BeaconMsg: Window._beacon,
           CommandMsg: Window._command, WorldState: Window._state, Status: Window._status,
           Report: Window._report}


def _sent(ns: int, what: str) -> None:
    if ns < 0:
        raise ProtocolError(f"{what}: a send time of {ns} ns", "range")


def _small(values, what: str) -> None:
    for x in values:
        if not -MAX_ABS <= x <= MAX_ABS:
            raise ProtocolError(f"{what}: {x!r} is beyond +-{MAX_ABS:g}", "range")


class Rejections:
    """What one receiver refused, counted by key and reason. At most ``KEYS`` keys are told
    apart (an open run's outsider can put on as many keys as it likes): the rest are counted
    under ``OTHER``, so the tally's memory does not grow with what it is sent."""

    KEYS = 256
    OTHER = "(other keys)"

    def __init__(self) -> None:
        self.total = 0
        self.by_key: dict[str, dict[str, int]] = {}

    def add(self, key: str, reason: str) -> int:
        """Count one; how many this receiver has refused so far."""
        if key not in self.by_key and len(self.by_key) >= self.KEYS:
            key = self.OTHER
        reasons = self.by_key.setdefault(key, {})
        reasons[reason] = reasons.get(reason, 0) + 1
        self.total += 1
        return self.total

    def per_key(self, top: int = 20) -> dict[str, int]:
        """The ``top`` keys with the most refused, each with its count."""
        counts = sorted(((sum(r.values()), k) for k, r in self.by_key.items()),
                        key=lambda x: (-x[0], x[1]))
        return {k: n for n, k in counts[:top]}

    def reasons(self, top: int = 20) -> dict[str, dict[str, int]]:
        """The same keys, each with its count per reason."""
        return {k: dict(sorted(self.by_key[k].items())) for k in self.per_key(top)}
