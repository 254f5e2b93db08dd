"""The wire protocol: every key expression and every message that crosses Zenoh.

Everything of a run lives under ``formation/<run>/``, so that runs never see each other.
docs/protocol.md documents it for programs outside the project.

Messages are little-endian binary, starting with a 4-byte header: b"FL", the protocol version
(1) and the message kind. Floats are IEEE 754 doubles, so they round-trip exactly. A payload
that does not decode raises ``ProtocolError``: receivers count it and carry on.
"""

from __future__ import annotations

import json
import re
import struct
from dataclasses import dataclass
from typing import Any

VERSION = 1
MAGIC = b"FL"
ROOT = "formation"
_RUN_RE = re.compile(r"^[A-Za-z0-9_\-]+$")


class ProtocolError(ValueError):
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
# Messages.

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


def kind_of(payload: bytes) -> int:
    if len(payload) < _HEADER.size or payload[:2] != MAGIC:
        raise ProtocolError("not a formation-lab message")
    return payload[3]


@dataclass(frozen=True)
class Sense:
    """World -> agent: the agent's own state at ``step`` (sim time ``t``)."""

    agent: int
    step: int
    t: float
    z: tuple[float, float]
    v: tuple[float, float]

    _S = struct.Struct("<Iqd4d")

    def encode(self) -> bytes:
        return _pack(SENSE, self._S.pack(self.agent, self.step, self.t, *self.z, *self.v))

    @classmethod
    def decode(cls, payload: bytes) -> Sense:
        a, k, t, zx, zy, vx, vy = _exact(cls._S, _unpack(payload, SENSE))
        return cls(a, k, t, (zx, zy), (vx, vy))


@dataclass(frozen=True)
class Hello:
    """Agent -> everyone, before the run starts: "my publications reach you"."""

    agent: int

    _S = struct.Struct("<I")

    def encode(self) -> bytes:
        return _pack(HELLO, self._S.pack(self.agent))

    @classmethod
    def decode(cls, payload: bytes) -> Hello:
        return cls(*_exact(cls._S, _unpack(payload, HELLO)))


@dataclass(frozen=True)
class BeaconMsg:
    """Agent -> everyone, at ``step``: its own state as it last sensed it (``sensed_step``)."""

    agent: int
    step: int
    sensed_step: int
    z: tuple[float, float]
    v: tuple[float, float]

    _S = struct.Struct("<Iqq4d")

    def encode(self) -> bytes:
        return _pack(BEACON, self._S.pack(self.agent, self.step, self.sensed_step, *self.z,
                                          *self.v))

    @classmethod
    def decode(cls, payload: bytes) -> BeaconMsg:
        a, k, s, zx, zy, vx, vy = _exact(cls._S, _unpack(payload, BEACON))
        return cls(a, k, s, (zx, zy), (vx, vy))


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

    _S = struct.Struct("<Iq6dBH")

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


@dataclass(frozen=True)
class Status:
    """World -> everyone: progress while running, then "done" or "error" (with a reason)."""

    state: str  # "running", "done", "error"
    step: int
    info: dict[str, Any]

    STATES = ("running", "done", "error")

    def encode(self) -> bytes:
        return _pack(STATUS, json.dumps({"state": self.state, "step": self.step,
                                         "info": self.info}).encode())

    @classmethod
    def decode(cls, payload: bytes) -> Status:
        try:
            d = json.loads(_unpack(payload, STATUS).decode())
            if d["state"] not in cls.STATES or not isinstance(d["step"], int):
                raise ProtocolError("status: unknown state")
            return cls(d["state"], d["step"], dict(d["info"]))
        except (ValueError, KeyError, TypeError) as exc:
            raise ProtocolError(f"status: {exc}") from None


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

    _S = struct.Struct("<qdH")
    _A = struct.Struct("<I6d")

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


def world_state(step: int, t: float, ids, z, v, u) -> WorldState:
    """A WorldState from per-agent lists of [x, y] (as ``ndarray.tolist()`` gives them)."""
    return WorldState(step, t, tuple(AgentState(a, tuple(z[i]), tuple(v[i]), tuple(u[i]))
                                     for i, a in enumerate(ids)))


def _exact(s: struct.Struct, body: bytes) -> tuple:
    if len(body) != s.size:
        raise ProtocolError(f"body of {len(body)} bytes, expected {s.size}")
    return s.unpack(body)


# The reply to a params query: the resolved scenario plus the run's settings, as JSON.


def encode_params(resolved: dict, run: dict) -> bytes:
    return json.dumps({"version": VERSION, "scenario": resolved, "run": run}).encode()


def decode_params(payload: bytes) -> tuple[dict, dict]:
    try:
        d = json.loads(payload.decode())
        if d.get("version") != VERSION:
            raise ProtocolError(f"params: protocol version {d.get('version')}, expected "
                                f"{VERSION}")
        return d["scenario"], d["run"]
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ProtocolError(f"params: {exc}") from None
