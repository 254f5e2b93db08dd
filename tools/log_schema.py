"""The JSON Schemas of a log's channels: the wire messages' own (``agent.protocol.SCHEMAS``)
and those of the channels only a log has (``/diagnostics``: tools/diagnostics.py)."""

from __future__ import annotations

from agent.protocol import SCHEMAS as WIRE_SCHEMAS
from tools import diagnostics

SCHEMAS: dict[str, dict] = {**WIRE_SCHEMAS, "formation.Diagnostics": diagnostics.SCHEMA}
