"""The JSON Schemas of a log's channels: the wire messages' own (``agent.protocol.SCHEMAS``)
and those of the channels only a log has (``/diagnostics``)."""

from __future__ import annotations

from agent.protocol import _INT, _NUM, _schema
from agent.protocol import SCHEMAS as WIRE_SCHEMAS

DIAGNOSTICS: dict = _schema("formation.Diagnostics", {
    "step": _INT, "t": _NUM,
    "min_distance": {"type": ["number", "null"]},
    "min_distance_pair": {"type": ["array", "null"], "items": _INT},
    "formation_error": _NUM,
    "active_pairs": {"type": "array", "items": {"type": "array", "items": _INT}},
    "n_active_pairs": _INT,
    "amax_agents": {"type": "array", "items": _INT},
    "amax_acted": {"type": "boolean"}})

SCHEMAS: dict[str, dict] = {**WIRE_SCHEMAS, "formation.Diagnostics": DIAGNOSTICS}
