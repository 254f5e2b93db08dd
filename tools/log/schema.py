"""The JSON Schemas of a log's channels: the wire messages' own (``agent.protocol.SCHEMAS``)
and those of the channels only a log has (``/diagnostics``: tools/log/diagnostics.py)."""

from __future__ import annotations

from agent.protocol import SCHEMAS as WIRE_SCHEMAS
from agent.protocol.base import INT, NUM, schema
from tools.log import diagnostics, plots

# /delays: one receiver's measured delays on one channel so far (tools/log/recorder.py)
DELAYS = schema("formation.Delays", {
    "t": NUM, "source": {"type": "string"}, "agent": INT, "channel": {"type": "string"},
    "count": INT, "late": INT, "p50": NUM, "p95": NUM, "p99": NUM, "max": NUM})

# /realtime: a realtime run's progress (tools/log/recorder.py); delays in ms
REALTIME = schema("formation.Realtime", {
    "t": NUM, "missed_deadline": INT, "missed_share": NUM, "late_agents": INT, "rtf": NUM,
    "delay_p99": NUM, "delay_max": NUM})

# /rejected: a payload that was not a message of the run (tools/log/recorder.py)
REJECTED = schema("formation.Rejected", {
    "key": {"type": "string"}, "reason": {"type": "string"}, "error": {"type": "string"},
    "bytes": INT, "head": {"type": "string"}})

SCHEMAS: dict[str, dict] = {**WIRE_SCHEMAS, "formation.Diagnostics": diagnostics.SCHEMA,
                            "formation.Delays": DELAYS, "formation.Rejected": REJECTED,
                            "formation.Realtime": REALTIME, "formation.Plots": plots.SCHEMA}
