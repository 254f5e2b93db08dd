"""The two messages whose body is JSON text (rare ones: clarity over bytes): STATUS, from the
world, and REPORT, from each agent, with the real delays both carry.

Their JSON is read strictly (``fields.loads``: bounded, no NaN, no key twice) and every field
by its type, and the message is rebuilt from the typed values only: what a receiver keeps,
and what a log stores of it, is exactly what the kind's JSON Schema describes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, ClassVar

from agent.delays import BINS
from agent.latency import CHANNELS
from agent.protocol import fields as F
from agent.protocol.base import (
    BOOL,
    INT,
    NUM,
    REPORT,
    STATUS,
    ProtocolError,
    array,
    dumps,
    pack,
    record,
    schema,
    unpack,
)

# A JSON body is refused beyond this many bytes unless the run allows more (the run's window
# does: agent/protocol/window.py); what the world and the agents send is far smaller.
JSON_LIMIT = 1 << 20
ERROR_TEXT = 4096  # characters of a status's error

# The delays measured on one link (agent/delays.py): milliseconds, and the histogram on the
# fixed logarithmic bins, as {bin, count} records.
DELAY_STATS = {"type": "object", "properties": {
    "channel": {"type": "string"}, "from": INT, "count": INT, "late": INT, "p50": NUM,
    "p95": NUM, "p99": NUM, "max": NUM, "hist": array(record({"bin": INT, "count": INT}))}}
_STATS = ("p50", "p95", "p99", "max")


def delay_entry(d: Any, what: str) -> dict[str, Any]:
    """One ``DELAY_STATS`` entry, typed (its keys in the order given, so it re-encodes to the
    same text): a known channel, a sender (-1: the world), counts, non-negative milliseconds,
    histogram bins that exist, once each."""
    d = F.record(d, ("channel", "from", "count", "late", *_STATS), ("hist",), what)
    return {k: _DELAY_FIELDS[k](v, f"{what}.{k}") for k, v in d.items()}


def _channel(x: Any, what: str) -> str:
    channel = F.text(x, what, 16)
    if channel not in CHANNELS:
        raise ProtocolError(f"{what}: {F.shown(channel)} is not one of {', '.join(CHANNELS)}",
                            "range")
    return channel


def _ms(x: Any, what: str) -> float:
    ms = F.number(x, what)
    if ms < 0:
        raise ProtocolError(f"{what}: a delay of {ms!r} ms", "range")
    return ms


def _hist(x: Any, what: str) -> list[dict[str, int]]:
    hist = [F.record(h, ("bin", "count"), what=f"{what}[]") for h in F.array(x, what)]
    out = [{k: (F.integer(v, f"{what}[].bin", 0, BINS - 1) if k == "bin"
                else F.count(v, f"{what}[].count")) for k, v in h.items()} for h in hist]
    if len({h["bin"] for h in out}) != len(out):
        raise ProtocolError(f"{what}: a bin given twice", "form")
    return out


_DELAY_FIELDS = {"channel": _channel, "from": lambda x, w: F.integer(x, w, -1, F.U32[1]),
                 "count": F.count, "late": F.count, "hist": _hist,
                 **{k: _ms for k in _STATS}}


def delay_entries(x: Any, what: str) -> tuple[dict[str, Any], ...]:
    return tuple(delay_entry(e, f"{what}[]") for e in F.array(x, what))


class _JsonMessage:
    """A message whose body is its JSON form."""

    KIND: ClassVar[int]
    NAME: ClassVar[str]

    def encode(self) -> bytes:
        return pack(self.KIND, json.dumps(self.to_json()).encode())

    def json_bytes(self) -> bytes:
        return dumps(self.to_json())

    @classmethod
    def decode(cls, payload: bytes, limit: int = JSON_LIMIT):
        body = unpack(payload, cls.KIND)
        return cls.from_json(F.loads(body, cls.NAME, limit))


@dataclass(frozen=True)
class Status(_JsonMessage):
    """World -> everyone: progress while running, then "done" or "error" (with a reason)."""

    state: str  # "running", "done", "error"
    step: int
    info: dict[str, Any]

    STATES: ClassVar[tuple[str, ...]] = ("running", "done", "error")
    KIND: ClassVar[int] = STATUS
    NAME: ClassVar[str] = "formation.Status"
    # ``info`` holds what the state reports (docs/protocol.md): progress, the closest approach,
    # or the error's reason; every key is optional.
    INFO: ClassVar[dict[str, Any]] = {
        "step": INT, "steps": INT, "t": NUM, "rtf": NUM, "min_distance": NUM,
        "missed_deadline": INT, "late_agents": INT, "error": {"type": "string"},
        "delays": array(DELAY_STATS), "overruns": INT, "late_commands": INT,
        "wall_time": NUM, "start_up": NUM}
    SCHEMA: ClassVar[dict] = schema(NAME, {
        "state": {"type": "string", "enum": list(STATES)}, "step": INT,
        "info": {"type": "object", "properties": INFO}})

    def to_json(self) -> dict:
        return {"state": self.state, "step": self.step, "info": self.info}

    @classmethod
    def from_json(cls, d: dict) -> Status:
        d = F.record(d, ("state", "step", "info"), what="status")
        state = F.text(d["state"], "status.state", 16)
        if state not in cls.STATES:
            raise ProtocolError(f"status: unknown state {F.shown(state)}", "range")
        return cls(state, F.integer(d["step"], "status.step"), _info(d["info"]))


def _info(d: Any) -> dict[str, Any]:
    """A status's info, rebuilt from its typed values."""
    d = F.record(d, (), tuple(Status.INFO), "status.info")
    out: dict[str, Any] = {}
    for key, value in d.items():
        what = f"status.info.{key}"
        if key == "error":
            out[key] = F.text(value, what, ERROR_TEXT)
        elif key == "delays":
            out[key] = list(delay_entries(value, what))
        elif Status.INFO[key] is INT:
            out[key] = F.count(value, what)
        else:
            out[key] = F.number(value, what)
    return out


@dataclass(frozen=True)
class Report(_JsonMessage):
    """Agent -> world: what it received, counted where it received it (``beacons``: (sender,
    count) by sender), what it sent (commands = ``steps``, ``beacons_sent``), what it dropped
    as malformed, and the real delays it measured (``delays``, per channel and sender). Sent
    once when its part is over (``final``) and, in realtime runs, every second before."""

    agent: int
    steps: int
    senses: int
    beacons: tuple[tuple[int, int], ...]
    malformed: int
    delays: tuple[dict[str, Any], ...] = ()
    beacons_sent: int = 0
    final: bool = True

    KIND: ClassVar[int] = REPORT
    NAME: ClassVar[str] = "formation.Report"
    SCHEMA: ClassVar[dict] = schema(NAME, {
        "agent": INT, "steps": INT, "senses": INT,
        "beacons": array(record({"from": INT, "count": INT})), "malformed": INT,
        "delays": array(DELAY_STATS), "beacons_sent": INT, "final": BOOL})

    def to_json(self) -> dict:
        return {"agent": self.agent, "steps": self.steps, "senses": self.senses,
                "beacons": [{"from": j, "count": n} for j, n in self.beacons],
                "malformed": self.malformed, "delays": list(self.delays),
                "beacons_sent": self.beacons_sent, "final": self.final}

    @classmethod
    def from_json(cls, d: dict) -> Report:
        d = F.record(d, ("agent", "steps", "senses", "beacons", "malformed", "delays",
                         "beacons_sent", "final"), what="report")
        beacons = tuple((F.integer(b["from"], "report.beacons[].from", *F.U32),
                         F.count(b["count"], "report.beacons[].count"))
                        for b in (F.record(x, ("from", "count"), what="report.beacons[]")
                                  for x in F.array(d["beacons"], "report.beacons")))
        if len({j for j, _ in beacons}) != len(beacons):
            raise ProtocolError("report.beacons: a sender given twice", "form")
        return cls(F.integer(d["agent"], "report.agent", *F.U32),
                   F.count(d["steps"], "report.steps"), F.count(d["senses"], "report.senses"),
                   beacons, F.count(d["malformed"], "report.malformed"),
                   delay_entries(d["delays"], "report.delays"),
                   F.count(d["beacons_sent"], "report.beacons_sent"),
                   F.flag(d["final"], "report.final"))
