"""Finding a run: asking its world for the run's parameters (a query on ``params``)."""

from __future__ import annotations

import json
import time

from agent.bus import Bus
from agent.errors import FormationError
from agent.protocol import VERSION, Keys, Params, ProtocolError, decode_params


class NoWorld(FormationError):
    """No world of the run answered the params query in time; str() is one line."""


def fetch_params(bus: Bus, keys: Keys, wait: float) -> Params:
    """Ask the world for the run's spec and settings, retrying until it answers or ``wait``
    seconds have passed."""
    deadline = time.monotonic() + wait
    last_error = "no world answered"
    while time.monotonic() < deadline:
        for reply in bus.query(keys.params, timeout=min(1.0, max(wait, 0.1))):
            if isinstance(reply, str):
                last_error = f"the world answered with {reply}"
                continue
            try:
                return decode_params(reply)
            except ProtocolError as exc:
                version = _version(reply)
                if version is not None and version != VERSION:  # no retry will change it
                    raise NoWorld(f"the world of run '{keys.run}' speaks protocol version "
                                  f"{version}; this agent speaks version {VERSION}") from None
                last_error = str(exc)
        time.sleep(0.1)
    raise NoWorld(f"{last_error} on {keys.params} within {wait:g} s; is the world of run "
                  f"'{keys.run}' running and reachable?")


def _version(payload: bytes) -> object:
    """The ``version`` a params reply says, whatever else it holds (None: it says none)."""
    try:
        d = json.loads(payload)
    except (ValueError, RecursionError):
        return None
    return d.get("version") if isinstance(d, dict) else None
