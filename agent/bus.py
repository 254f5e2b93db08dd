"""The seam between the process loops and the network: a small interface, the way httpx has
a transport.

The agent and world loops (and the recorder, viewer and replay) talk only to a ``Bus``:

- ``publisher(key)`` -> something with ``put(payload)``;
- ``channel(key)`` subscribes with a FIFO of samples that the loop reads itself, with
  ``recv(channel, timeout)`` (blocking) or ``try_recv(channel)``;
- ``listen(key, tag)`` and ``watch(key, tag)`` turn rare control messages and liveliness
  changes into ``Event``s in the bus's mailbox, drained with ``events()``. An event that
  arrives while the loop is blocked in ``recv`` ends that wait (``recv`` returns None), so a
  loop never misses one;
- ``token(key)`` declares a liveliness token, ``serve(key, payload)`` answers queries on a key
  with a fixed payload, ``query(key, timeout)`` asks one;
- ``close()`` undeclares everything and closes the session, whatever state it is in.

Two implementations: ``agent.zenoh_bus.ZenohBus`` (real Zenoh sessions; integration tests use
it) and ``agent.memory_bus.MemoryNetwork`` (in one process, for unit tests of the real loops).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from agent.errors import FormationError


class BusError(FormationError, RuntimeError):
    """A bus that cannot be configured or opened; str() is one line."""


@dataclass(frozen=True)
class Event:
    """A control event: a message on a ``listen``ed key (``data`` is its payload) or a
    liveliness change on a ``watch``ed one (``data`` is True when the token appeared)."""

    tag: str
    key: str
    data: bytes | bool


class Publisher(Protocol):
    def put(self, payload: bytes) -> None: ...

    def has_subscribers(self) -> bool: ...


class Channel(Protocol):
    key: str


class Bus(Protocol):
    def publisher(self, key: str, *, express: bool = False,
                  remote_only: bool = False) -> Publisher:
        """A publisher on ``key``. Puts block rather than drop when the link is congested (a
        lockstep run waits for every message it sends). ``express`` sends at once instead of
        batching; ``remote_only`` keeps the process's own subscriptions from receiving it."""
        ...

    def channel(self, key: str) -> Channel: ...

    def recv(self, channel: Channel, timeout: float | None = None) -> tuple[str, bytes] | None:
        """The next sample of ``channel`` as (key, payload); None when an event is waiting in
        the mailbox or ``timeout`` seconds have passed."""
        ...

    def try_recv(self, channel: Channel) -> tuple[str, bytes] | None: ...

    def listen(self, key: str, tag: str) -> None: ...

    def watch(self, key: str, tag: str) -> None:
        """Liveliness changes of tokens matching ``key``, those already there included."""
        ...

    def events(self) -> list[Event]: ...

    def token(self, key: str) -> object: ...

    def serve(self, key: str, payload: bytes) -> None: ...

    def query(self, key: str, timeout: float) -> list[bytes | str]:
        """The replies to a query on ``key``: payloads, or error texts for error replies."""
        ...

    def close(self) -> None: ...
