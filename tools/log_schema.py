"""The JSON Schemas of a log's channels: the wire messages' own (``agent.protocol.SCHEMAS``)
and those of the channels only a log has (``/diagnostics``)."""

from __future__ import annotations

from agent.protocol import SCHEMAS as WIRE_SCHEMAS
from agent.protocol.base import INT, NUM, schema

DIAGNOSTICS: dict = schema("formation.Diagnostics", {
    "step": INT, "t": NUM,
    "min_distance": {"type": ["number", "null"]},
    "min_distance_pair": {"type": ["array", "null"], "items": INT},
    "formation_error": NUM,
    "active_pairs": {"type": "array", "items": {"type": "array", "items": INT}},
    "n_active_pairs": INT,
    "amax_agents": {"type": "array", "items": INT},
    "amax_acted": {"type": "boolean"}})

SCHEMAS: dict[str, dict] = {**WIRE_SCHEMAS, "formation.Diagnostics": DIAGNOSTICS}
