"""The JSON Schemas of a log's channels: the wire messages' own (``agent.protocol.SCHEMAS``)
and those of the channels only a log has (``/diagnostics``: tools/log/diagnostics.py)."""

from __future__ import annotations

from agent.protocol import SCHEMAS as WIRE_SCHEMAS
from agent.protocol.base import INT, NUM, schema
from tools.log import diagnostics

# /delays: one receiver's measured delays on one channel so far (tools/log/recorder.py)
DELAYS = schema("formation.Delays", {
    "t": NUM, "source": {"type": "string"}, "agent": INT, "channel": {"type": "string"},
    "count": INT, "late": INT, "p50": NUM, "p95": NUM, "p99": NUM, "max": NUM})

# /rejected: a payload that was not a message of the run (tools/log/recorder.py)
REJECTED = schema("formation.Rejected", {
    "key": {"type": "string"}, "reason": {"type": "string"}, "error": {"type": "string"},
    "bytes": INT, "head": {"type": "string"}})

SCHEMAS: dict[str, dict] = {**WIRE_SCHEMAS, "formation.Diagnostics": diagnostics.SCHEMA,
                            "formation.Delays": DELAYS, "formation.Rejected": REJECTED}
