"""The wire protocol: every key expression and every message that crosses Zenoh, in both
of its forms.

Everything of a run lives under ``formation/<run>/``, so that runs never see each other.
docs/protocol.md documents it for programs outside the project.

On the wire, messages are little-endian binary, starting with a 4-byte header: b"FL", the
protocol version (1) and the message kind. Floats are IEEE 754 doubles, so they round-trip
exactly. In a log, each message is JSON with the JSON Schema of its kind (``SCHEMAS``); both
conversions are exact, so a logged message turns back into the very bytes that were sent. A
payload that does not decode raises ``ProtocolError``: receivers count it and carry on.

The params reply (``encode_params``) carries the ``RunSpec`` every process of the run builds
its part from, as JSON.
"""

from __future__ import annotations

import json
import math
import re
import struct
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, ClassVar

from agent.errors import FormationError
from agent.latency import CHANNELS, LatencyModel, LinkModel
from agent.params import METHODS, SWITCHES, ControlParams
from agent.saturation import KINDS
from agent.spec import AgentStart, Edge, RunSpec

VERSION = 1
MAGIC = b"FL"
ROOT = "formation"
_RUN_RE = re.compile(r"^[A-Za-z0-9_\-]+$")


class ProtocolError(FormationError, ValueError):
    """A payload or key that is not a message of this protocol."""


# --------------------------------------------------------------------------------------------
# Key expressions.


def check_run(run: str) -> str:
    if not _RUN_RE.match(run):
        raise ProtocolError(f"run id {run!r}: use letters, digits, '_' and '-' only")
    return run


class Keys:
    """The key expressions of one run."""

    def __init__(self, run: str) -> None:
        self.run = check_run(run)
        self.prefix = f"{ROOT}/{run}"

    # liveliness tokens
    @property
    def world_alive(self) -> str:
        return f"{self.prefix}/alive/world"

    def agent_alive(self, agent: int | str) -> str:
        """Declared once the agent's subscriptions are in place (presence)."""
        return f"{self.prefix}/alive/agent/{agent}"

    def agent_ready(self, agent: int | str) -> str:
        """Declared once the agent has heard every peer's hello (its links work)."""
        return f"{self.prefix}/ready/agent/{agent}"

    @property
    def recorder_ready(self) -> str:
        """Declared by a recorder once it records everything; a world started with
        --expect-recorder waits for it."""
        return f"{self.prefix}/ready/recorder"

    # queryable
    @property
    def params(self) -> str:
        return f"{self.prefix}/params"

    # data
    def sense(self, agent: int | str) -> str:
        return f"{self.prefix}/sense/{agent}"

    def hello(self, agent: int | str) -> str:
        return f"{self.prefix}/hello/{agent}"

    def beacon(self, agent: int | str) -> str:
        return f"{self.prefix}/beacon/{agent}"

    def cmd(self, agent: int | str) -> str:
        return f"{self.prefix}/cmd/{agent}"

    @property
    def state(self) -> str:
        return f"{self.prefix}/state"

    @property
    def status(self) -> str:
        return f"{self.prefix}/status"

    @property
    def everything(self) -> str:
        return f"{self.prefix}/**"


def agent_of(key: str) -> int:
    """The agent id that ends a per-agent key (``.../beacon/3`` -> 3)."""
    tail = key.rsplit("/", 1)[-1]
    if not tail.isdigit():
        raise ProtocolError(f"key {key!r} does not end in an agent id")
    return int(tail)


# --------------------------------------------------------------------------------------------
# Messages: each kind with its bytes (encode/decode) and its JSON form (to_json/from_json).

SENSE, HELLO, BEACON, COMMAND, STATUS, STATE = 1, 2, 3, 4, 5, 6
_HEADER = struct.Struct("<2sBB")


def _pack(kind: int, body: bytes) -> bytes:
    return _HEADER.pack(MAGIC, VERSION, kind) + body


def _unpack(payload: bytes, kind: int) -> bytes:
    if len(payload) < _HEADER.size:
        raise ProtocolError(f"payload of {len(payload)} bytes is shorter than the header")
    magic, version, got = _HEADER.unpack_from(payload)
    if magic != MAGIC:
        raise ProtocolError("payload does not start with b'FL'")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version}, expected {VERSION}")
    if got != kind:
        raise ProtocolError(f"message kind {got}, expected {kind}")
    return payload[_HEADER.size:]


def _exact(s: struct.Struct, body: bytes) -> tuple:
    if len(body) != s.size:
        raise ProtocolError(f"body of {len(body)} bytes, expected {s.size}")
    return s.unpack(body)


def kind_of(payload: bytes) -> int:
    if len(payload) < _HEADER.size or payload[:2] != MAGIC:
        raise ProtocolError("not a formation-lab message")
    return payload[3]


# JSON helpers: a vector is {"x": ..., "y": ...}.

def _v(p: tuple[float, float]) -> dict:
    return {"x": p[0], "y": p[1]}


def _t(d: dict) -> tuple[float, float]:
    return (float(d["x"]), float(d["y"]))


_VEC = {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}},
        "required": ["x", "y"], "additionalProperties": False}
_INT = {"type": "integer"}
_NUM = {"type": "number"}


def _schema(title: str, props: dict[str, Any], required: list[str] | None = None) -> dict:
    """A JSON Schema every Foxglove-type viewer parses: one type per field, no nulls."""
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
            "type": "object", "properties": props,
            "required": list(props) if required is None else required,
            "additionalProperties": False}


@dataclass(frozen=True)
class Sense:
    """World -> agent: the agent's own state at ``step`` (sim time ``t``)."""

    agent: int
    step: int
    t: float
    z: tuple[float, float]
    v: tuple[float, float]

    KIND: ClassVar[int] = SENSE
    NAME: ClassVar[str] = "formation.Sense"
    SCHEMA: ClassVar[dict] = _schema(NAME, {"agent": _INT, "step": _INT, "t": _NUM,
                                            "position": _VEC, "velocity": _VEC})
    _S: ClassVar[struct.Struct] = struct.Struct("<Iqd4d")

    def encode(self) -> bytes:
        return _pack(SENSE, self._S.pack(self.agent, self.step, self.t, *self.z, *self.v))

    @classmethod
    def decode(cls, payload: bytes) -> Sense:
        a, k, t, zx, zy, vx, vy = _exact(cls._S, _unpack(payload, SENSE))
        return cls(a, k, t, (zx, zy), (vx, vy))

    def to_json(self) -> dict:
        return {"agent": self.agent, "step": self.step, "t": self.t, "position": _v(self.z),
                "velocity": _v(self.v)}

    @classmethod
    def from_json(cls, d: dict) -> Sense:
        return cls(d["agent"], d["step"], float(d["t"]), _t(d["position"]), _t(d["velocity"]))


@dataclass(frozen=True)
class Hello:
    """Agent -> everyone, before the run starts: "my publications reach you"."""

    agent: int

    KIND: ClassVar[int] = HELLO
    NAME: ClassVar[str] = "formation.Hello"
    SCHEMA: ClassVar[dict] = _schema(NAME, {"agent": _INT})
    _S: ClassVar[struct.Struct] = struct.Struct("<I")

    def encode(self) -> bytes:
        return _pack(HELLO, self._S.pack(self.agent))

    @classmethod
    def decode(cls, payload: bytes) -> Hello:
        return cls(*_exact(cls._S, _unpack(payload, HELLO)))

    def to_json(self) -> dict:
        return {"agent": self.agent}

    @classmethod
    def from_json(cls, d: dict) -> Hello:
        return cls(d["agent"])


@dataclass(frozen=True)
class BeaconMsg:
    """Agent -> everyone, at ``step``: its own state as it last sensed it (``sensed_step``)."""

    agent: int
    step: int
    sensed_step: int
    z: tuple[float, float]
    v: tuple[float, float]

    KIND: ClassVar[int] = BEACON
    NAME: ClassVar[str] = "formation.Beacon"
    SCHEMA: ClassVar[dict] = _schema(NAME, {"agent": _INT, "step": _INT, "sensed_step": _INT,
                                            "position": _VEC, "velocity": _VEC})
    _S: ClassVar[struct.Struct] = struct.Struct("<Iqq4d")

    def encode(self) -> bytes:
        return _pack(BEACON, self._S.pack(self.agent, self.step, self.sensed_step, *self.z,
                                          *self.v))

    @classmethod
    def decode(cls, payload: bytes) -> BeaconMsg:
        a, k, s, zx, zy, vx, vy = _exact(cls._S, _unpack(payload, BEACON))
        return cls(a, k, s, (zx, zy), (vx, vy))

    def to_json(self) -> dict:
        return {"agent": self.agent, "step": self.step, "sensed_step": self.sensed_step,
                "position": _v(self.z), "velocity": _v(self.v)}

    @classmethod
    def from_json(cls, d: dict) -> BeaconMsg:
        return cls(d["agent"], d["step"], d["sensed_step"], _t(d["position"]),
                   _t(d["velocity"]))


@dataclass(frozen=True)
class CommandMsg:
    """Agent -> world, at ``step``: u_i and what went into it (for the record).

    ``active`` lists the peers whose delta_ij was on, ``amax`` whether the a_max bound acted.
    """

    agent: int
    step: int
    u: tuple[float, float]
    gamma: tuple[float, float]
    beta: tuple[float, float]
    amax: bool
    active: tuple[int, ...]

    KIND: ClassVar[int] = COMMAND
    NAME: ClassVar[str] = "formation.Command"
    SCHEMA: ClassVar[dict] = _schema(NAME, {
        "agent": _INT, "step": _INT, "u": _VEC, "gamma": _VEC, "beta": _VEC,
        "amax": {"type": "boolean"}, "active": {"type": "array", "items": _INT}})
    _S: ClassVar[struct.Struct] = struct.Struct("<Iq6dBH")

    def encode(self) -> bytes:
        head = self._S.pack(self.agent, self.step, *self.u, *self.gamma, *self.beta,
                            1 if self.amax else 0, len(self.active))
        return _pack(COMMAND, head + struct.pack(f"<{len(self.active)}I", *self.active))

    @classmethod
    def decode(cls, payload: bytes) -> CommandMsg:
        body = _unpack(payload, COMMAND)
        if len(body) < cls._S.size:
            raise ProtocolError(f"command of {len(body)} bytes is too short")
        a, k, ux, uy, gx, gy, bx, by, amax, n = cls._S.unpack_from(body)
        rest = body[cls._S.size:]
        if len(rest) != 4 * n or amax > 1:
            raise ProtocolError("command: malformed list of active peers")
        return cls(a, k, (ux, uy), (gx, gy), (bx, by), bool(amax),
                   struct.unpack(f"<{n}I", rest))

    def to_json(self) -> dict:
        return {"agent": self.agent, "step": self.step, "u": _v(self.u),
                "gamma": _v(self.gamma), "beta": _v(self.beta), "amax": self.amax,
                "active": list(self.active)}

    @classmethod
    def from_json(cls, d: dict) -> CommandMsg:
        return cls(d["agent"], d["step"], _t(d["u"]), _t(d["gamma"]), _t(d["beta"]),
                   bool(d["amax"]), tuple(d["active"]))


@dataclass(frozen=True)
class Status:
    """World -> everyone: progress while running, then "done" or "error" (with a reason)."""

    state: str  # "running", "done", "error"
    step: int
    info: dict[str, Any]

    STATES: ClassVar[tuple[str, ...]] = ("running", "done", "error")
    KIND: ClassVar[int] = STATUS
    NAME: ClassVar[str] = "formation.Status"
    # ``info`` holds what the state reports (docs/protocol.md): progress, the closest approach,
    # or the error's reason; every key is optional.
    SCHEMA: ClassVar[dict] = _schema(NAME, {
        "state": {"type": "string", "enum": list(STATES)}, "step": _INT,
        "info": {"type": "object", "properties": {
            "step": _INT, "steps": _INT, "t": _NUM, "rtf": _NUM, "min_distance": _NUM,
            "missed_deadline": _INT, "error": {"type": "string"}}}})

    def encode(self) -> bytes:
        return _pack(STATUS, json.dumps(self.to_json()).encode())

    @classmethod
    def decode(cls, payload: bytes) -> Status:
        try:
            return cls.from_json(json.loads(_unpack(payload, STATUS).decode()))
        except (ValueError, KeyError, TypeError) as exc:
            raise ProtocolError(f"status: {exc}") from exc

    def to_json(self) -> dict:
        return {"state": self.state, "step": self.step, "info": self.info}

    @classmethod
    def from_json(cls, d: dict) -> Status:
        if d["state"] not in cls.STATES or not isinstance(d["step"], int):
            raise ProtocolError("status: unknown state")
        return cls(d["state"], d["step"], dict(d["info"]))


@dataclass(frozen=True)
class AgentState:
    id: int
    z: tuple[float, float]
    v: tuple[float, float]
    u: tuple[float, float]  # the input the world applies over [t, t + dt)


@dataclass(frozen=True)
class WorldState:
    """World -> listeners, once per step: the true state of every agent at ``step`` and the
    input applied from there. The last one (step = steps) has u = 0: nothing follows it."""

    step: int
    t: float
    agents: tuple[AgentState, ...]

    KIND: ClassVar[int] = STATE
    NAME: ClassVar[str] = "formation.WorldState"
    SCHEMA: ClassVar[dict] = _schema(NAME, {
        "step": _INT, "t": _NUM,
        "agents": {"type": "array", "items": {
            "type": "object",
            "properties": {"id": _INT, "position": _VEC, "velocity": _VEC, "u": _VEC},
            "required": ["id", "position", "velocity", "u"], "additionalProperties": False}}})
    _S: ClassVar[struct.Struct] = struct.Struct("<qdH")
    _A: ClassVar[struct.Struct] = struct.Struct("<I6d")

    def encode(self) -> bytes:
        parts = [self._S.pack(self.step, self.t, len(self.agents))]
        parts += [self._A.pack(a.id, *a.z, *a.v, *a.u) for a in self.agents]
        return _pack(STATE, b"".join(parts))

    @classmethod
    def decode(cls, payload: bytes) -> WorldState:
        body = _unpack(payload, STATE)
        if len(body) < cls._S.size:
            raise ProtocolError(f"state of {len(body)} bytes is too short")
        step, t, n = cls._S.unpack_from(body)
        if len(body) != cls._S.size + n * cls._A.size:
            raise ProtocolError(f"state: {len(body)} bytes do not hold {n} agents")
        agents = []
        for k in range(n):
            a, zx, zy, vx, vy, ux, uy = cls._A.unpack_from(body, cls._S.size + k * cls._A.size)
            agents.append(AgentState(a, (zx, zy), (vx, vy), (ux, uy)))
        return cls(step, t, tuple(agents))

    def to_json(self) -> dict:
        return {"step": self.step, "t": self.t,
                "agents": [{"id": a.id, "position": _v(a.z), "velocity": _v(a.v),
                            "u": _v(a.u)} for a in self.agents]}

    @classmethod
    def from_json(cls, d: dict) -> WorldState:
        return cls(d["step"], float(d["t"]), tuple(
            AgentState(a["id"], _t(a["position"]), _t(a["velocity"]), _t(a["u"]))
            for a in d["agents"]))


def world_state(step: int, t: float, ids, z, v, u) -> WorldState:
    """A WorldState from per-agent lists of [x, y] (as ``ndarray.tolist()`` gives them)."""
    return WorldState(step, t, tuple(AgentState(a, tuple(z[i]), tuple(v[i]), tuple(u[i]))
                                     for i, a in enumerate(ids)))


Message = Sense | Hello | BeaconMsg | CommandMsg | Status | WorldState
MESSAGES: tuple[type, ...] = (Sense, Hello, BeaconMsg, CommandMsg, Status, WorldState)
_BY_KIND = {cls.KIND: cls for cls in MESSAGES}
_BY_NAME = {cls.NAME: cls for cls in MESSAGES}
SCHEMAS: dict[str, dict] = {cls.NAME: cls.SCHEMA for cls in MESSAGES}


def decode(payload: bytes) -> Message:
    """Any wire payload as its message; ProtocolError if it is not one."""
    cls = _BY_KIND.get(kind_of(payload))
    if cls is None:
        raise ProtocolError(f"unknown message kind {payload[3]}")
    return cls.decode(payload)


def from_json(name: str, d: dict) -> Message:
    """The message of schema ``name`` from its JSON form (the inverse of ``to_json``)."""
    cls = _BY_NAME.get(name)
    if cls is None:
        raise ProtocolError(f"no wire message for schema {name}")
    try:
        return cls.from_json(d)
    except (KeyError, TypeError, ValueError) as exc:
        raise ProtocolError(f"{name}: {exc!r} in its JSON form") from exc


def dumps(d: dict) -> bytes:
    """Compact JSON, as the log stores it."""
    return json.dumps(d, separators=(",", ":")).encode()


# --------------------------------------------------------------------------------------------
# The reply to a params query: the run's spec, the resolved scenario (for listeners that show
# it) and the run's settings, as JSON.


def encode_params(spec: RunSpec, resolved: Mapping[str, Any], run: Mapping[str, Any]) -> bytes:
    return json.dumps({"version": VERSION, "spec": spec_to_json(spec),
                       "scenario": dict(resolved), "run": dict(run)}).encode()


@dataclass(frozen=True)
class Params:
    spec: RunSpec
    scenario: dict[str, Any]  # the resolved scenario, every key of a scenario file
    run: dict[str, Any]  # mode, host, ...


def decode_params(payload: bytes) -> Params:
    try:
        d = json.loads(payload.decode())
        if not isinstance(d, dict) or d.get("version") != VERSION:
            got = d.get("version") if isinstance(d, dict) else None
            raise ProtocolError(f"params: protocol version {got}, expected {VERSION}")
        if not isinstance(d["scenario"], dict) or not isinstance(d["run"], dict):
            raise ProtocolError("params: scenario and run must be objects")
        return Params(spec_from_json(d["spec"]), d["scenario"], d["run"])
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        if isinstance(exc, ProtocolError):
            raise
        raise ProtocolError(f"params: {exc!r}") from exc


def spec_to_json(spec: RunSpec) -> dict[str, Any]:
    return {
        "dt": spec.dt, "duration": spec.duration,
        "control": {f.name: getattr(spec.control, f.name) for f in fields(ControlParams)},
        "agents": [{"id": a.id, "position": list(a.position), "velocity": list(a.velocity)}
                   for a in spec.agents],
        "edges": [{"from": e.src, "to": e.dst, "c": list(e.c)} for e in spec.edges],
        "latency": spec.latency.to_dict(),
    }


def spec_from_json(d: dict[str, Any]) -> RunSpec:
    """A RunSpec from the wire, every value checked for its type (the world validated the
    scenario; this guards against a payload that is not one)."""
    ctl = {}
    for f in fields(ControlParams):
        want = type(f.default)
        x = d["control"][f.name]
        ctl[f.name] = _str(x, f.name) if want is str else _bool(x, f.name) if want is bool \
            else _finite(x, f.name)
    for key, allowed in (("method", METHODS), ("switch", SWITCHES), ("saturation", KINDS)):
        if ctl[key] not in allowed:
            raise ProtocolError(f"params: control.{key} {ctl[key]!r} is not one of {allowed}")
    agents = tuple(sorted((AgentStart(_uint(a["id"], "agent id"), _vec(a["position"]),
                                      _vec(a["velocity"])) for a in d["agents"]),
                          key=lambda a: a.id))
    edges = tuple(Edge(_uint(e["from"], "edge"), _uint(e["to"], "edge"), _vec(e["c"]))
                  for e in d["edges"])
    return RunSpec(_finite(d["dt"], "dt"), _finite(d["duration"], "duration"),
                   ControlParams(**ctl), agents, edges, _latency(d["latency"]))


def _latency(d: dict[str, Any]) -> LatencyModel:
    def link(x: dict) -> LinkModel:
        return LinkModel(*(_finite(x[k], k) for k in ("delay", "jitter", "loss")))

    links = {(_uint(x["from"], "link"), _uint(x["to"], "link")): link(x) for x in d["links"]}
    return LatencyModel(**{ch: link(d[ch]) for ch in CHANNELS}, links=links,
                        seed=_int(d["seed"], "latency seed"))


def _finite(x: Any, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        raise ProtocolError(f"params: {what} must be a finite number, got {x!r}")
    return float(x)


def _int(x: Any, what: str) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise ProtocolError(f"params: {what} must be an integer, got {x!r}")
    return x


def _uint(x: Any, what: str) -> int:
    if _int(x, what) < 0:
        raise ProtocolError(f"params: {what} must be >= 0, got {x!r}")
    return x


def _str(x: Any, what: str) -> str:
    if not isinstance(x, str):
        raise ProtocolError(f"params: {what} must be a string, got {x!r}")
    return x


def _bool(x: Any, what: str) -> bool:
    if not isinstance(x, bool):
        raise ProtocolError(f"params: {what} must be true or false, got {x!r}")
    return x


def _vec(x: Any) -> tuple[float, float]:
    if not isinstance(x, list) or len(x) != 2:
        raise ProtocolError(f"params: expected [x, y], got {x!r}")
    return (_finite(x[0], "coordinate"), _finite(x[1], "coordinate"))
