"""An in-memory bus: several ``MemoryBus`` endpoints of one ``MemoryNetwork`` in one process.

It behaves as the Zenoh bus does for what the loops rely on: a put reaches every matching
channel and listener of every endpoint (its own too, unless ``remote_only``), in the order
of the puts; liveliness tokens appear to watchers (those already there when a watcher is
declared included) and disappear when undeclared or when their endpoint closes; a query gets
the payload of every matching ``serve``. Delivery is synchronous, so a test that drives one
side of a run by hand knows exactly what the other side has received.

For unit tests of the real process loops: no sockets, no threads of its own. ``sent`` keeps
every put, for assertions; ``drop`` (a predicate on key and payload) loses messages on
purpose.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from agent.bus import BusError, Event


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh's key expression rule for a concrete ``key``: ``*`` is one chunk, ``**`` any
    number of chunks (none included)."""
    return _match(pattern.split("/"), key.split("/"))


def _match(pat: list[str], key: list[str]) -> bool:
    if not pat:
        return not key
    if pat[0] == "**":
        return any(_match(pat[1:], key[k:]) for k in range(len(key) + 1))
    if not key:
        return False
    return (pat[0] == "*" or pat[0] == key[0]) and _match(pat[1:], key[1:])


@dataclass
class _Channel:
    key: str
    queue: collections.deque = field(default_factory=collections.deque)


class _Publisher:
    def __init__(self, bus: MemoryBus, key: str, remote_only: bool) -> None:
        self.bus, self.key, self.remote_only = bus, key, remote_only

    def put(self, payload: bytes) -> None:
        self.bus.network.put(self.bus, self.key, bytes(payload), self.remote_only)

    def has_subscribers(self) -> bool:
        return self.bus.network.has_subscribers(self.key, self.bus if self.remote_only
                                                else None)


class MemoryNetwork:
    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.buses: list[MemoryBus] = []
        self.tokens: collections.Counter[str] = collections.Counter()
        self.sent: list[tuple[str, str, bytes]] = []  # (endpoint name, key, payload)
        self.drop: Callable[[str, bytes], bool] = lambda key, payload: False

    def bus(self, name: str = "") -> MemoryBus:
        with self.lock:
            b = MemoryBus(self, name)
            self.buses.append(b)
            return b

    def put(self, sender: MemoryBus, key: str, payload: bytes, remote_only: bool = False
            ) -> None:
        with self.lock:
            if sender.closed:
                raise BusError(f"{sender.name}: put on {key} after close")
            self.sent.append((sender.name, key, payload))
            if self.drop(key, payload):
                return
            for b in self.buses:
                if not (remote_only and b is sender):
                    b.deliver(key, payload)

    def has_subscribers(self, key: str, besides: MemoryBus | None) -> bool:
        with self.lock:
            return any(b is not besides and b.subscribed(key) for b in self.buses)

    def set_token(self, key: str, alive: bool) -> None:
        with self.lock:
            before = self.tokens[key] > 0
            self.tokens[key] += 1 if alive else -1
            if self.tokens[key] <= 0:
                del self.tokens[key]
            if before != (self.tokens[key] > 0):
                for b in self.buses:
                    b.liveliness(key, not before)

    def query(self, key: str) -> list[bytes | str]:
        with self.lock:
            return [payload for b in self.buses for k, payload in b.served.items()
                    if key_matches(key, k)]

    def remove(self, bus: MemoryBus) -> None:
        with self.lock:
            if bus in self.buses:
                self.buses.remove(bus)


class MemoryBus:
    """One endpoint (one process's session) of a ``MemoryNetwork``."""

    def __init__(self, network: MemoryNetwork, name: str) -> None:
        self.network, self.name = network, name
        self.cond = threading.Condition(network.lock)
        self.channels: list[_Channel] = []
        self.listens: list[tuple[str, str]] = []
        self.watches: list[tuple[str, str]] = []
        self.mailbox: collections.deque[Event] = collections.deque()
        self.tokens: list[str] = []
        self.served: dict[str, bytes] = {}
        self.closed = False

    # --- what the network calls -------------------------------------------------------------

    def deliver(self, key: str, payload: bytes) -> None:
        for ch in self.channels:
            if key_matches(ch.key, key):
                ch.queue.append((key, payload))
        for pattern, tag in self.listens:
            if key_matches(pattern, key):
                self.mailbox.append(Event(tag, key, payload))
        self.cond.notify_all()

    def liveliness(self, key: str, alive: bool) -> None:
        for pattern, tag in self.watches:
            if key_matches(pattern, key):
                self.mailbox.append(Event(tag, key, alive))
        self.cond.notify_all()

    def subscribed(self, key: str) -> bool:
        return any(key_matches(p, key) for p in
                   [c.key for c in self.channels] + [p for p, _ in self.listens])

    # --- the Bus interface ------------------------------------------------------------------

    def publisher(self, key: str, *, express: bool = False,
                  remote_only: bool = False) -> _Publisher:
        return _Publisher(self, key, remote_only)

    def channel(self, key: str) -> _Channel:
        with self.cond:
            ch = _Channel(key)
            self.channels.append(ch)
            return ch

    def recv(self, channel: _Channel, timeout: float | None = None) -> tuple[str, bytes] | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self.cond:
            while not channel.queue and not self.mailbox:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self.cond.wait(left)
            return channel.queue.popleft() if channel.queue and not self.mailbox else None

    def try_recv(self, channel: _Channel) -> tuple[str, bytes] | None:
        with self.cond:
            return channel.queue.popleft() if channel.queue else None

    def listen(self, key: str, tag: str) -> None:
        with self.cond:
            self.listens.append((key, tag))

    def watch(self, key: str, tag: str) -> None:
        with self.cond:
            self.watches.append((key, tag))
            for k in self.network.tokens:
                if key_matches(key, k):
                    self.mailbox.append(Event(tag, k, True))

    def events(self) -> list[Event]:
        with self.cond:
            out = list(self.mailbox)
            self.mailbox.clear()
            return out

    def token(self, key: str) -> str:
        with self.cond:
            self.tokens.append(key)
            self.network.set_token(key, True)
            return key

    def serve(self, key: str, payload: bytes) -> None:
        with self.cond:
            self.served[key] = payload

    def query(self, key: str, timeout: float) -> list[bytes | str]:
        return self.network.query(key)

    def close(self) -> None:
        """The endpoint goes away (as a process that exits or dies): its tokens disappear."""
        with self.cond:
            if self.closed:
                return
            self.closed = True
            self.network.remove(self)
            for key in self.tokens:
                self.network.set_token(key, False)
            self.tokens.clear()
