"""How wire messages are written to an MCAP log: as JSON with a JSON Schema per kind.

Foxglove decodes JSON channels that carry a ``jsonschema`` schema and its Plot panel can plot
their fields. Every conversion here is exact both ways (floats as JSON numbers round-trip),
so ``formation replay`` turns a logged message back into the very payload that was on the
wire.
"""

from __future__ import annotations

import json
from typing import Any

from agent import protocol
from agent.protocol import (
    AgentState,
    BeaconMsg,
    CommandMsg,
    Hello,
    ProtocolError,
    Sense,
    Status,
    WorldState,
)
from tools import diagnostics

_VEC = {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}},
        "required": ["x", "y"], "additionalProperties": False}
_INT = {"type": "integer"}
# What a world puts in a status' info (docs/protocol.md); a field with no value is left out,
# and a key not listed here is allowed (Foxglove's schema parser needs an object's properties).
_STATUS_INFO = {"type": "object", "properties": {
    "step": _INT, "steps": _INT, "t": {"type": "number"}, "rtf": {"type": "number"},
    "min_distance": {"type": "number"}, "missed_deadline": _INT, "error": {"type": "string"}}}


def _schema(title: str, props: dict[str, Any]) -> dict:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
            "type": "object", "properties": props, "required": list(props),
            "additionalProperties": False}


SCHEMAS: dict[str, dict] = {
    "formation.Sense": _schema("formation.Sense", {
        "agent": _INT, "step": _INT, "t": {"type": "number"}, "position": _VEC,
        "velocity": _VEC}),
    "formation.Hello": _schema("formation.Hello", {"agent": _INT}),
    "formation.Beacon": _schema("formation.Beacon", {
        "agent": _INT, "step": _INT, "sensed_step": _INT, "position": _VEC, "velocity": _VEC}),
    "formation.Command": _schema("formation.Command", {
        "agent": _INT, "step": _INT, "u": _VEC, "gamma": _VEC, "beta": _VEC,
        "amax": {"type": "boolean"}, "active": {"type": "array", "items": _INT}}),
    "formation.Status": _schema("formation.Status", {
        "state": {"type": "string", "enum": list(Status.STATES)}, "step": _INT,
        "info": _STATUS_INFO}),
    "formation.WorldState": _schema("formation.WorldState", {
        "step": _INT, "t": {"type": "number"},
        "agents": {"type": "array", "items": {
            "type": "object",
            "properties": {"id": _INT, "position": _VEC, "velocity": _VEC, "u": _VEC},
            "required": ["id", "position", "velocity", "u"], "additionalProperties": False}}}),
    "formation.Diagnostics": diagnostics.SCHEMA,  # not a wire message: tools/diagnostics.py
}

KIND_SCHEMA = {protocol.SENSE: "formation.Sense", protocol.HELLO: "formation.Hello",
               protocol.BEACON: "formation.Beacon", protocol.COMMAND: "formation.Command",
               protocol.STATUS: "formation.Status", protocol.STATE: "formation.WorldState"}
_CLASSES = {protocol.SENSE: Sense, protocol.HELLO: Hello, protocol.BEACON: BeaconMsg,
            protocol.COMMAND: CommandMsg, protocol.STATUS: Status, protocol.STATE: WorldState}


def _v(p: tuple[float, float]) -> dict:
    return {"x": p[0], "y": p[1]}


def _t(d: dict) -> tuple[float, float]:
    return (float(d["x"]), float(d["y"]))


def decode(payload: bytes):
    """A wire payload as a protocol message object; ProtocolError if it is not one."""
    kind = protocol.kind_of(payload)
    cls = _CLASSES.get(kind)
    if cls is None:
        raise ProtocolError(f"unknown message kind {kind}")
    return cls.decode(payload)


def to_json(msg) -> dict:
    if isinstance(msg, Sense):
        return {"agent": msg.agent, "step": msg.step, "t": msg.t, "position": _v(msg.z),
                "velocity": _v(msg.v)}
    if isinstance(msg, Hello):
        return {"agent": msg.agent}
    if isinstance(msg, BeaconMsg):
        return {"agent": msg.agent, "step": msg.step, "sensed_step": msg.sensed_step,
                "position": _v(msg.z), "velocity": _v(msg.v)}
    if isinstance(msg, CommandMsg):
        return {"agent": msg.agent, "step": msg.step, "u": _v(msg.u), "gamma": _v(msg.gamma),
                "beta": _v(msg.beta), "amax": msg.amax, "active": list(msg.active)}
    if isinstance(msg, Status):
        return {"state": msg.state, "step": msg.step, "info": msg.info}
    if isinstance(msg, WorldState):
        return {"step": msg.step, "t": msg.t,
                "agents": [{"id": a.id, "position": _v(a.z), "velocity": _v(a.v), "u": _v(a.u)}
                           for a in msg.agents]}
    raise TypeError(type(msg))


def from_json(schema: str, d: dict):
    """The inverse of ``to_json``."""
    if schema == "formation.Sense":
        return Sense(d["agent"], d["step"], float(d["t"]), _t(d["position"]), _t(d["velocity"]))
    if schema == "formation.Hello":
        return Hello(d["agent"])
    if schema == "formation.Beacon":
        return BeaconMsg(d["agent"], d["step"], d["sensed_step"], _t(d["position"]),
                         _t(d["velocity"]))
    if schema == "formation.Command":
        return CommandMsg(d["agent"], d["step"], _t(d["u"]), _t(d["gamma"]), _t(d["beta"]),
                          bool(d["amax"]), tuple(d["active"]))
    if schema == "formation.Status":
        return Status(d["state"], d["step"], d["info"])
    if schema == "formation.WorldState":
        return WorldState(d["step"], float(d["t"]), tuple(
            AgentState(a["id"], _t(a["position"]), _t(a["velocity"]), _t(a["u"]))
            for a in d["agents"]))
    raise ProtocolError(f"no wire message for schema {schema}")


def dumps(d: dict) -> bytes:
    return json.dumps(d, separators=(",", ":")).encode()
