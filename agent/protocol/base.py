"""What every message of the protocol shares: the header, the error, and the JSON helpers."""

from __future__ import annotations

import json
import math
import struct
from typing import Any

from agent.errors import FormationError

VERSION = 3  # 3: the params reply's spec carries each agent's own law (docs/protocol.md)
MAGIC = b"FL"
ROOT = "formation"
HEADER = struct.Struct("<2sBB")
SENSE, HELLO, BEACON, COMMAND, STATUS, STATE, REPORT = 1, 2, 3, 4, 5, 6, 7


# Why a receiver refused a payload, in a word it counts by (docs/protocol.md, "Validation").
REASONS = ("key", "size", "header", "form", "nonfinite", "range", "agent", "step")


class ProtocolError(FormationError, ValueError):
    """A payload or key that is not a message of this protocol (or not one of the run's);
    ``reason`` is one of ``REASONS``."""

    def __init__(self, message: str, reason: str = "form") -> None:
        super().__init__(message)
        self.reason = reason


def pack(kind: int, body: bytes) -> bytes:
    return HEADER.pack(MAGIC, VERSION, kind) + body


def unpack(payload: bytes, kind: int) -> bytes:
    """The body of a message of ``kind``; ProtocolError if the header says otherwise."""
    if len(payload) < HEADER.size:
        raise ProtocolError(f"payload of {len(payload)} bytes is shorter than the header",
                            "header")
    magic, version, got = HEADER.unpack_from(payload)
    if magic != MAGIC:
        raise ProtocolError("payload does not start with b'FL'", "header")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version}, expected {VERSION}", "header")
    if got != kind:
        raise ProtocolError(f"message kind {got}, expected {kind}", "header")
    return payload[HEADER.size:]


def kind_of(payload: bytes) -> int:
    if len(payload) < HEADER.size or payload[:2] != MAGIC:
        raise ProtocolError("not a formation-lab message", "header")
    return payload[3]


def finite(values, what: str) -> None:
    """Every float of a message must be finite: a NaN or an infinity is never applied."""
    for x in values:
        if not math.isfinite(x):
            raise ProtocolError(f"{what}: a non-finite value ({x!r})", "nonfinite")


def head(s: struct.Struct, body: bytes, what: str) -> tuple[tuple, bytes]:
    """A fixed head ``s`` and the rest of ``body``."""
    if len(body) < s.size:
        raise ProtocolError(f"{what} of {len(body)} bytes is too short")
    return s.unpack_from(body), body[s.size:]


def items(s: struct.Struct, rest: bytes, n: int, what: str) -> list[tuple]:
    """``n`` records ``s`` that must fill ``rest`` exactly."""
    if len(rest) != n * s.size:
        raise ProtocolError(f"{what}: {len(rest)} bytes do not hold {n} entries")
    return list(s.iter_unpack(rest))


# JSON forms: a vector is {"x": ..., "y": ...}; every schema is one a Foxglove-type viewer
# parses: one type per field, no nulls, enums with their type, objects with their properties.

def vec(p: tuple[float, float]) -> dict:
    return {"x": p[0], "y": p[1]}


def unvec(d: dict) -> tuple[float, float]:
    return (float(d["x"]), float(d["y"]))


VEC = {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}},
       "required": ["x", "y"], "additionalProperties": False}
INT = {"type": "integer"}
NUM = {"type": "number"}
BOOL = {"type": "boolean"}


def array(of: dict) -> dict:
    return {"type": "array", "items": of}


def record(props: dict[str, Any], required: list[str] | None = None) -> dict:
    return {"type": "object", "properties": props,
            "required": list(props) if required is None else required,
            "additionalProperties": False}


def schema(title: str, props: dict[str, Any], required: list[str] | None = None) -> dict:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
            **record(props, required)}


def dumps(d: dict) -> bytes:
    """Compact JSON, as the log stores it."""
    return json.dumps(d, separators=(",", ":")).encode()
