"""The wire protocol: every key expression and every message that crosses Zenoh, in both of
its forms. This package is the one place that owns them; everyone imports from here.

- ``keys``: everything of run <run> lives under ``formation/<run>/``, so runs never see each
  other;
- ``messages``: each kind as little-endian bytes on the wire (a 4-byte header: b"FL", the
  protocol version, the kind; floats as IEEE 754 doubles, so they round-trip exactly) and as
  the JSON a log stores, with its JSON Schema; both conversions are exact, so a logged
  message turns back into the very bytes that were sent;
- ``params``: the reply to the params query, which carries the ``RunSpec``.

- ``window``: what a message of one run may say (``Window``), and ``Window.receive``, the one
  validation every receiver makes of what comes off the wire (``Window.logged`` of what a log
  holds).

A payload that does not decode, or does not fit the run, raises ``ProtocolError`` with a
``reason``: receivers count it and carry on.
docs/protocol.md documents all of it for programs outside the project.
"""

from agent.protocol.base import (
    BEACON,
    COMMAND,
    HELLO,
    MAGIC,
    REASONS,
    REPORT,
    ROOT,
    SENSE,
    STATE,
    STATUS,
    VERSION,
    ProtocolError,
    dumps,
    kind_of,
)
from agent.protocol.keys import Keys, agent_of, check_run, run_id_for
from agent.protocol.messages import (
    MESSAGES,
    SCHEMAS,
    AgentState,
    BeaconMsg,
    CommandMsg,
    Hello,
    Message,
    Report,
    Sense,
    Status,
    WorldState,
    by_name,
    decode,
    from_json,
    world_state,
)
from agent.protocol.params import Params, decode_params, encode_params, spec_from_json, spec_to_json
from agent.protocol.window import MAX_ABS, Window

__all__ = [
    "BEACON", "COMMAND", "HELLO", "MAGIC", "MAX_ABS", "REASONS", "REPORT", "ROOT", "SENSE",
    "STATE", "STATUS", "VERSION", "ProtocolError", "dumps", "kind_of", "Keys", "agent_of",
    "check_run", "run_id_for",
    "MESSAGES", "SCHEMAS", "AgentState", "BeaconMsg", "CommandMsg", "Hello", "Message",
    "Report", "Sense", "Status", "WorldState", "by_name", "decode", "from_json", "world_state",
    "Params", "decode_params", "encode_params", "spec_from_json", "spec_to_json", "Window",
]
