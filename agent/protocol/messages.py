"""Every message of the protocol, each kind with its two forms: the bytes on the wire
(``encode``/``decode``) and the JSON a log stores (``to_json``/``from_json``, ``SCHEMA``).

``sent_ns`` is the sender's clock when it sent the message (CLOCK_MONOTONIC on one host; see
docs/protocol.md): receivers measure real delays with it, nothing else depends on it.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, ClassVar

from agent.protocol import fields as F
from agent.protocol.base import (
    BEACON,
    BOOL,
    COMMAND,
    HELLO,
    INT,
    NUM,
    SENSE,
    STATE,
    VEC,
    ProtocolError,
    array,
    dumps,
    finite,
    head,
    items,
    kind_of,
    pack,
    record,
    schema,
    unpack,
    vec,
)
from agent.protocol.reports import Report, Status

Vec = tuple[float, float]
_R = float.__repr__  # what json.dumps writes for a float (of any float subclass)
_U32 = F.U32


def _id(x: Any, what: str) -> int:
    return F.integer(x, what, *_U32)


def _vj(p: Vec) -> str:
    """``vec(p)`` as compact JSON."""
    return f'{{"x":{_R(p[0])},"y":{_R(p[1])}}}'


@dataclass(frozen=True)
class Sense:
    """World -> agent i, at ``step`` (sim time ``t``): i's own state and, in sensor mode, the
    agents its range sensor finds within range, as (id, measured position), by id."""

    agent: int
    step: int
    t: float
    sent_ns: int
    z: Vec
    v: Vec
    sensed: tuple[tuple[int, Vec], ...] = ()

    KIND: ClassVar[int] = SENSE
    NAME: ClassVar[str] = "formation.Sense"
    SCHEMA: ClassVar[dict] = schema(NAME, {
        "agent": INT, "step": INT, "t": NUM, "sent_ns": INT, "position": VEC, "velocity": VEC,
        "sensed": array(record({"id": INT, "position": VEC}))})
    _HEAD: ClassVar[struct.Struct] = struct.Struct("<Iqdq4dH")
    _ITEM: ClassVar[struct.Struct] = struct.Struct("<I2d")

    def encode(self) -> bytes:
        body = [self._HEAD.pack(self.agent, self.step, self.t, self.sent_ns, *self.z, *self.v,
                                len(self.sensed))]
        body += [self._ITEM.pack(j, *z) for j, z in self.sensed]
        return pack(SENSE, b"".join(body))

    @classmethod
    def decode(cls, payload: bytes) -> Sense:
        (a, k, t, sent, zx, zy, vx, vy, n), rest = head(cls._HEAD, unpack(payload, SENSE),
                                                        "sense")
        readings = items(cls._ITEM, rest, n, "sense")
        finite((t, zx, zy, vx, vy, *(c for r in readings for c in r[1:])), "sense")
        sensed = tuple((j, (x, y)) for j, x, y in readings)
        return cls(a, k, t, sent, (zx, zy), (vx, vy), sensed)

    def to_json(self) -> dict:
        return {"agent": self.agent, "step": self.step, "t": self.t, "sent_ns": self.sent_ns,
                "position": vec(self.z), "velocity": vec(self.v),
                "sensed": [{"id": j, "position": vec(z)} for j, z in self.sensed]}

    def json_bytes(self) -> bytes:
        """``dumps(self.to_json())``, five times faster (the recorder writes one per agent and
        step); tests/test_protocol.py holds the two equal."""
        sensed = ",".join(f'{{"id":{j},"position":{_vj(z)}}}' for j, z in self.sensed)
        return (f'{{"agent":{self.agent},"step":{self.step},"t":{_R(self.t)},'
                f'"sent_ns":{self.sent_ns},"position":{_vj(self.z)},"velocity":{_vj(self.v)},'
                f'"sensed":[{sensed}]}}').encode()

    @classmethod
    def from_json(cls, d: dict) -> Sense:
        d = F.record(d, ("agent", "step", "t", "sent_ns", "position", "velocity", "sensed"),
                     what="sense")
        readings = [F.record(s, ("id", "position"), what="sense.sensed[]")
                    for s in F.array(d["sensed"], "sense.sensed")]
        if len(readings) > 0xFFFF:
            raise ProtocolError("sense: more readings than its u16 count holds", "size")
        return cls(_id(d["agent"], "sense.agent"), F.integer(d["step"], "sense.step"),
                   F.number(d["t"], "sense.t"), F.integer(d["sent_ns"], "sense.sent_ns"),
                   F.vector(d["position"], "sense.position"),
                   F.vector(d["velocity"], "sense.velocity"),
                   tuple((_id(s["id"], "sense.sensed[].id"),
                          F.vector(s["position"], "sense.sensed[].position"))
                         for s in readings))


@dataclass(frozen=True)
class Hello:
    """Agent -> the agents that hear it, before the run starts: "my messages reach you"."""

    agent: int

    KIND: ClassVar[int] = HELLO
    NAME: ClassVar[str] = "formation.Hello"
    SCHEMA: ClassVar[dict] = schema(NAME, {"agent": INT})
    _S: ClassVar[struct.Struct] = struct.Struct("<I")

    def encode(self) -> bytes:
        return pack(HELLO, self._S.pack(self.agent))

    @classmethod
    def decode(cls, payload: bytes) -> Hello:
        body = unpack(payload, HELLO)
        if len(body) != cls._S.size:
            raise ProtocolError(f"hello of {len(body)} bytes, expected {cls._S.size}", "size")
        return cls(*cls._S.unpack(body))

    def to_json(self) -> dict:
        return {"agent": self.agent}

    def json_bytes(self) -> bytes:
        return dumps(self.to_json())

    @classmethod
    def from_json(cls, d: dict) -> Hello:
        return cls(_id(F.record(d, ("agent",), what="hello")["agent"], "hello.agent"))


@dataclass(frozen=True)
class BeaconMsg:
    """Agent -> the agents that hear it, at ``step``: its own state as it last sensed it, and
    the stamp of that sensing (``sensed_step``; -1: the initial state)."""

    agent: int
    step: int
    sensed_step: int
    sent_ns: int
    z: Vec
    v: Vec

    KIND: ClassVar[int] = BEACON
    NAME: ClassVar[str] = "formation.Beacon"
    SCHEMA: ClassVar[dict] = schema(NAME, {
        "agent": INT, "step": INT, "sensed_step": INT, "sent_ns": INT, "position": VEC,
        "velocity": VEC})
    _S: ClassVar[struct.Struct] = struct.Struct("<Iqqq4d")

    def encode(self) -> bytes:
        return pack(BEACON, self._S.pack(self.agent, self.step, self.sensed_step,
                                         self.sent_ns, *self.z, *self.v))

    @classmethod
    def decode(cls, payload: bytes) -> BeaconMsg:
        body = unpack(payload, BEACON)
        if len(body) != cls._S.size:
            raise ProtocolError(f"beacon of {len(body)} bytes, expected {cls._S.size}", "size")
        a, k, s, sent, zx, zy, vx, vy = cls._S.unpack(body)
        finite((zx, zy, vx, vy), "beacon")
        return cls(a, k, s, sent, (zx, zy), (vx, vy))

    def to_json(self) -> dict:
        return {"agent": self.agent, "step": self.step, "sensed_step": self.sensed_step,
                "sent_ns": self.sent_ns, "position": vec(self.z), "velocity": vec(self.v)}

    def json_bytes(self) -> bytes:
        """``dumps(self.to_json())``, faster (as ``Sense.json_bytes``)."""
        return (f'{{"agent":{self.agent},"step":{self.step},"sensed_step":{self.sensed_step},'
                f'"sent_ns":{self.sent_ns},"position":{_vj(self.z)},'
                f'"velocity":{_vj(self.v)}}}').encode()

    @classmethod
    def from_json(cls, d: dict) -> BeaconMsg:
        d = F.record(d, ("agent", "step", "sensed_step", "sent_ns", "position", "velocity"),
                     what="beacon")
        return cls(_id(d["agent"], "beacon.agent"), F.integer(d["step"], "beacon.step"),
                   F.integer(d["sensed_step"], "beacon.sensed_step"),
                   F.integer(d["sent_ns"], "beacon.sent_ns"),
                   F.vector(d["position"], "beacon.position"),
                   F.vector(d["velocity"], "beacon.velocity"))


@dataclass(frozen=True)
class CommandMsg:
    """Agent -> world, at ``step``: u_i and what went into it.

    ``active`` lists the agents whose delta_ij was on, ``amax`` whether the a_max bound acted.
    ``sense_stamp`` is the stamp of the own state (and readings) it used; in realtime,
    ``heard`` lists (j, step) of every beacon it used, so a run's message fates can be
    replayed exactly (empty in lockstep, where the latency model fixes them).
    """

    agent: int
    step: int
    sent_ns: int
    u: Vec
    gamma: Vec
    beta: Vec
    amax: bool
    active: tuple[int, ...]
    sense_stamp: int = -1
    heard: tuple[tuple[int, int], ...] = ()

    KIND: ClassVar[int] = COMMAND
    NAME: ClassVar[str] = "formation.Command"
    SCHEMA: ClassVar[dict] = schema(NAME, {
        "agent": INT, "step": INT, "sent_ns": INT, "u": VEC, "gamma": VEC, "beta": VEC,
        "amax": BOOL, "active": array(INT), "sense_stamp": INT,
        "heard": array(record({"id": INT, "step": INT}))})
    _HEAD: ClassVar[struct.Struct] = struct.Struct("<Iqq6dBqHH")
    _HEARD: ClassVar[struct.Struct] = struct.Struct("<Iq")

    def encode(self) -> bytes:
        body = [self._HEAD.pack(self.agent, self.step, self.sent_ns, *self.u, *self.gamma,
                                *self.beta, 1 if self.amax else 0, self.sense_stamp,
                                len(self.active), len(self.heard)),
                struct.pack(f"<{len(self.active)}I", *self.active)]
        body += [self._HEARD.pack(j, s) for j, s in self.heard]
        return pack(COMMAND, b"".join(body))

    @classmethod
    def decode(cls, payload: bytes) -> CommandMsg:
        (a, k, sent, ux, uy, gx, gy, bx, by, amax, stamp, n, m), rest = head(
            cls._HEAD, unpack(payload, COMMAND), "command")
        if amax > 1 or len(rest) < 4 * n:
            raise ProtocolError("command: malformed flag or list of active agents", "form")
        finite((ux, uy, gx, gy, bx, by), "command")
        active = struct.unpack(f"<{n}I", rest[:4 * n])
        heard = tuple(items(cls._HEARD, rest[4 * n:], m, "command"))
        return cls(a, k, sent, (ux, uy), (gx, gy), (bx, by), bool(amax), active, stamp, heard)

    def to_json(self) -> dict:
        return {"agent": self.agent, "step": self.step, "sent_ns": self.sent_ns,
                "u": vec(self.u), "gamma": vec(self.gamma), "beta": vec(self.beta),
                "amax": self.amax, "active": list(self.active), "sense_stamp": self.sense_stamp,
                "heard": [{"id": j, "step": s} for j, s in self.heard]}

    def json_bytes(self) -> bytes:
        """``dumps(self.to_json())``, faster (as ``Sense.json_bytes``)."""
        heard = ",".join(f'{{"id":{j},"step":{k}}}' for j, k in self.heard)
        return (f'{{"agent":{self.agent},"step":{self.step},"sent_ns":{self.sent_ns},'
                f'"u":{_vj(self.u)},"gamma":{_vj(self.gamma)},"beta":{_vj(self.beta)},'
                f'"amax":{"true" if self.amax else "false"},'
                f'"active":[{",".join(map(str, self.active))}],'
                f'"sense_stamp":{self.sense_stamp},"heard":[{heard}]}}').encode()

    @classmethod
    def from_json(cls, d: dict) -> CommandMsg:
        d = F.record(d, ("agent", "step", "sent_ns", "u", "gamma", "beta", "amax", "active",
                         "sense_stamp", "heard"), what="command")
        active = tuple(_id(j, "command.active[]") for j in F.array(d["active"],
                                                                   "command.active"))
        heard = tuple((_id(h["id"], "command.heard[].id"),
                       F.integer(h["step"], "command.heard[].step"))
                      for h in (F.record(x, ("id", "step"), what="command.heard[]")
                                for x in F.array(d["heard"], "command.heard")))
        if max(len(active), len(heard)) > 0xFFFF:
            raise ProtocolError("command: a list longer than its u16 count holds", "size")
        return cls(_id(d["agent"], "command.agent"), F.integer(d["step"], "command.step"),
                   F.integer(d["sent_ns"], "command.sent_ns"), F.vector(d["u"], "command.u"),
                   F.vector(d["gamma"], "command.gamma"), F.vector(d["beta"], "command.beta"),
                   F.flag(d["amax"], "command.amax"), active,
                   F.integer(d["sense_stamp"], "command.sense_stamp"), heard)


@dataclass(frozen=True)
class AgentState:
    id: int
    z: Vec
    v: Vec
    u: Vec  # the input the world applies over [t, t + dt)
    held: int = -1  # stamp of the command that u is (-1: none yet; -2: zero, the agent left)


@dataclass(frozen=True)
class WorldState:
    """World -> listeners, once per step: the true state of every agent at ``step`` and the
    input applied from there. The last one (step = steps) has u = 0: nothing follows it."""

    step: int
    t: float
    agents: tuple[AgentState, ...]

    KIND: ClassVar[int] = STATE
    NAME: ClassVar[str] = "formation.WorldState"
    SCHEMA: ClassVar[dict] = schema(NAME, {
        "step": INT, "t": NUM,
        "agents": array(record({"id": INT, "position": VEC, "velocity": VEC, "u": VEC,
                                "held": INT}))})
    _HEAD: ClassVar[struct.Struct] = struct.Struct("<qdH")
    _A: ClassVar[struct.Struct] = struct.Struct("<I6dq")

    def encode(self) -> bytes:
        parts = [self._HEAD.pack(self.step, self.t, len(self.agents))]
        parts += [self._A.pack(a.id, *a.z, *a.v, *a.u, a.held) for a in self.agents]
        return pack(STATE, b"".join(parts))

    @classmethod
    def decode(cls, payload: bytes) -> WorldState:
        (step, t, n), rest = head(cls._HEAD, unpack(payload, STATE), "state")
        agents = tuple(AgentState(a, (zx, zy), (vx, vy), (ux, uy), h)
                       for a, zx, zy, vx, vy, ux, uy, h in items(cls._A, rest, n, "state"))
        finite((t, *(c for a in agents for c in (*a.z, *a.v, *a.u))), "state")
        return cls(step, t, agents)

    def to_json(self) -> dict:
        return {"step": self.step, "t": self.t,
                "agents": [{"id": a.id, "position": vec(a.z), "velocity": vec(a.v),
                            "u": vec(a.u), "held": a.held} for a in self.agents]}

    def json_bytes(self) -> bytes:
        """``dumps(self.to_json())``, faster (as ``Sense.json_bytes``)."""
        agents = ",".join(f'{{"id":{a.id},"position":{_vj(a.z)},"velocity":{_vj(a.v)},'
                          f'"u":{_vj(a.u)},"held":{a.held}}}' for a in self.agents)
        return f'{{"step":{self.step},"t":{_R(self.t)},"agents":[{agents}]}}'.encode()

    @classmethod
    def from_json(cls, d: dict) -> WorldState:
        d = F.record(d, ("step", "t", "agents"), what="state")
        agents = [F.record(a, ("id", "position", "velocity", "u", "held"),
                           what="state.agents[]") for a in F.array(d["agents"], "state.agents")]
        if len(agents) > 0xFFFF:
            raise ProtocolError("state: more agents than its u16 count holds", "size")
        return cls(F.integer(d["step"], "state.step"), F.number(d["t"], "state.t"), tuple(
            AgentState(_id(a["id"], "state.agents[].id"),
                       F.vector(a["position"], "state.agents[].position"),
                       F.vector(a["velocity"], "state.agents[].velocity"),
                       F.vector(a["u"], "state.agents[].u"),
                       F.integer(a["held"], "state.agents[].held")) for a in agents))


def world_state(step: int, t: float, ids, z, v, u, held=None) -> WorldState:
    """A WorldState from per-agent lists of [x, y] (as ``ndarray.tolist()`` gives them) and,
    optionally, the stamps of the commands held."""
    held = held if held is not None else [-1] * len(ids)
    return WorldState(step, t, tuple(AgentState(a, tuple(z[i]), tuple(v[i]), tuple(u[i]),
                                                held[i]) for i, a in enumerate(ids)))


Message = Sense | Hello | BeaconMsg | CommandMsg | Status | Report | WorldState
MESSAGES: tuple[type, ...] = (Sense, Hello, BeaconMsg, CommandMsg, Status, Report, WorldState)
_BY_KIND = {cls.KIND: cls for cls in MESSAGES}
_BY_NAME = {cls.NAME: cls for cls in MESSAGES}
SCHEMAS: dict[str, dict] = {cls.NAME: cls.SCHEMA for cls in MESSAGES}


def decode(payload: bytes) -> Message:
    """Any wire payload as its message; ProtocolError if it is not one."""
    cls = _BY_KIND.get(kind_of(payload))
    if cls is None:
        raise ProtocolError(f"unknown message kind {payload[3]}", "header")
    return cls.decode(payload)


def from_json(name: str, d: dict) -> Message:
    """The message of schema ``name`` from its JSON form (the inverse of ``to_json``): every
    field checked for its type (agent/protocol/fields.py), so ProtocolError, never a KeyError
    or a TypeError, for what is not one."""
    cls = _BY_NAME.get(name)
    if cls is None:
        raise ProtocolError(f"no wire message for schema {F.shown(name)}", "form")
    return cls.from_json(d)


def by_name(name: str) -> type | None:
    """The message class of a log's schema name (None for a schema that is not a message)."""
    return _BY_NAME.get(name)
