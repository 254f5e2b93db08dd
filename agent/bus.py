"""Opening Zenoh sessions with configurations that stay on this machine by default.

Zenoh's own defaults listen on every interface and scout over multicast. Every configuration
made here turns multicast scouting off and, unless the user gives endpoints or a config file
of their own, uses tcp/127.0.0.1 only.

The world is a peer that listens; agents (and every other tool) are clients that connect to
it, and the world routes their messages to each other.
"""

from __future__ import annotations

import json
import re
import socket
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh


class BusError(RuntimeError):
    """A Zenoh session that cannot be configured or opened; str() is one line."""


def one_line(exc: BaseException) -> str:
    """Zenoh's errors span lines and end with the Rust source location: keep the message."""
    text = " ".join(part.strip() for part in str(exc).splitlines() if part.strip())
    text = re.sub(r"\s+at /\S+\.rs:\d+\.?", "", text)
    return re.sub(r"\s+", " ", text).strip()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def make_config(mode: str, *, listen: Sequence[str] = (), connect: Sequence[str] = (),
                config_file: str | Path | None = None) -> zenoh.Config:
    """A Zenoh configuration: the user's file if given, then our settings on top of it."""
    if config_file is not None:
        try:
            conf = zenoh.Config.from_file(str(config_file))
        except Exception as exc:  # zenoh raises ZError with the parser's message
            raise BusError(f"--zenoh-config {config_file}: {one_line(exc)}") from None
    else:
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("mode", json.dumps(mode))
    if listen or config_file is None:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect or config_file is None:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def open_session(conf: zenoh.Config, wait: float = 0.0) -> zenoh.Session:
    """Open a session; retry for up to ``wait`` seconds while nothing listens yet (a process
    started by hand may come up before the world it connects to)."""
    deadline = time.monotonic() + wait
    while True:
        try:
            return zenoh.open(conf)
        except Exception as exc:
            if time.monotonic() >= deadline:
                raise BusError(f"cannot open a Zenoh session: {one_line(exc)}") from None
        time.sleep(0.2)


def undeclare_all(entities: list) -> None:
    """Undeclare subscribers, publishers and tokens, newest first, whatever state the session
    is in: what must not be skipped is closing the session afterwards."""
    for entity in reversed(entities):
        try:
            entity.undeclare()
        except Exception:  # already gone with its session
            pass
    entities.clear()
