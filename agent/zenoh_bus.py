"""The bus over real Zenoh sessions, with configurations that stay on this machine by default.

Zenoh's own defaults listen on every interface and scout over multicast. Every configuration
made here turns multicast scouting off and, unless the user gives endpoints or a config file
of their own, uses tcp/127.0.0.1 only. The world is a peer that listens; agents (and every
other tool) are clients that connect to it, and the world routes their messages.

How ``ZenohBus`` receives. Data goes into Zenoh FIFO channels that the loop's own thread
reads: the receiving Zenoh thread hands a sample straight to it. With a callback per
subscriber, zenoh-python hands it first to a Python thread of its own and the callback then
to the loop, which made ten-agent lockstep runs 1.2x slower (measured; docs/performance.md).
The rare control events (``listen``, ``watch``) come by callbacks into a mailbox; one that
arrives while the loop is blocked on a channel wakes it with a session-local sample whose
payload only this process knows. zenoh-python's ``recv`` has no timeout, so a waker thread
sends the same wake-up when a ``recv`` deadline passes; it sleeps until the nearest deadline
and is only disturbed when a deadline comes sooner than the one it sleeps towards.

A signal wakes a blocked ``recv`` too. Python runs its signal handlers (SIGTERM and Ctrl-C
unwind every process: agent/lifeline.py) only between bytecodes, and zenoh-python's ``recv``
looks for them only every 100 ms or so: the world, waiting for its agents, took that long to
start ending (measured 88 ms). The bus takes the interpreter's wake-up fd, which the C-level
handler writes to, and a thread that reads it wakes the loop at once.
"""

from __future__ import annotations

import collections
import json
import os
import re
import signal
import socket
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh
from zenoh import CongestionControl, Locality
from zenoh.handlers import FifoChannel

from agent.bus import BusError, Event
from agent.lifeline import signals_deferred

# Room in each data channel. When one is full, Zenoh's receiving thread waits, and what comes
# behind on the link with it. Loops empty their channels every step; the rest is room for
# garbage from outside.
CHANNEL_CAPACITY = 1 << 16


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
            raise BusError(f"--zenoh-config {config_file}: {one_line(exc)}") from exc
    else:
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
        # Zenoh maps a 16 MB shared-memory segment per session by default, which our small
        # messages never need: it cost every agent process 16 MB of resident memory
        # (measured: 50 -> 34 MB per agent of a 50-agent run).
        conf.insert_json5("transport/shared_memory/enabled", "false")
    conf.insert_json5("mode", json.dumps(mode))
    for key, endpoints in (("listen", listen), ("connect", connect)):
        if endpoints or config_file is None:
            try:
                conf.insert_json5(f"{key}/endpoints", json.dumps(list(endpoints)))
            except Exception as exc:  # ZError: an endpoint not of the form PROTOCOL/ADDRESS
                raise BusError(f"--{key} {' '.join(endpoints)}: {one_line(exc)}") from exc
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
                raise BusError(f"cannot open a Zenoh session: {one_line(exc)}") from exc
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


class _Publisher:
    def __init__(self, pub: zenoh.Publisher) -> None:
        self._pub = pub
        self.put = pub.put

    def has_subscribers(self) -> bool:
        return bool(self._pub.matching_status.matching)


class _Channel:
    def __init__(self, key: str, sub: zenoh.Subscriber) -> None:
        self.key = key
        self.sub = sub


class _SignalWaker:
    """Calls ``wake`` whenever a signal with a Python handler arrives (the module's docstring
    says why), through the interpreter's wake-up fd. Only in the main thread, and only if
    nothing else (another bus, an asyncio loop) holds the fd."""

    def __init__(self, wake, read_fd: int, write_fd: int) -> None:
        self.wake, self.read_fd, self.write_fd = wake, read_fd, write_fd
        threading.Thread(target=self._loop, name="bus-signals", daemon=True).start()

    @classmethod
    def install(cls, wake) -> _SignalWaker | None:
        if threading.current_thread() is not threading.main_thread():
            return None
        r, w = os.pipe()
        os.set_blocking(w, False)  # the C handler must never block
        held = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        if held != -1:  # another bus's, or an asyncio loop's: it stays theirs
            signal.set_wakeup_fd(held)
            os.close(r)
            os.close(w)
            return None
        return cls(wake, r, w)

    def _loop(self) -> None:
        try:
            while os.read(self.read_fd, 64):  # b"": the bus closed the write end
                self.wake()
        except OSError:
            pass
        finally:
            os.close(self.read_fd)

    def remove(self) -> None:
        try:
            held = signal.set_wakeup_fd(-1)
        except ValueError:  # closed from another thread: the pipe stays open, and the wakes
            return  # go to a bus that waits for nothing (later buses in this process: none)
        if held != self.write_fd:  # taken over meanwhile (asyncio does not ask): give it back
            signal.set_wakeup_fd(held)
        os.close(self.write_fd)


class ZenohBus:
    """A ``Bus`` over one Zenoh session, which it owns and closes; ``share`` gives the agents
    of a host (agent/host.py) buses of their own over the same session."""

    def __init__(self, session: zenoh.Session, *, _owner: ZenohBus | None = None) -> None:
        self.session = session
        self._owner = _owner  # None: this bus owns the session
        self._declared: list = []
        self._mailbox: collections.deque[Event] = collections.deque()
        self._blocked: str | None = None  # the channel key the loop waits on, if it does
        # One wake-up payload per session: a wake-up put on a key that two buses of the
        # session read (two agents of a host hearing the same peer) reaches both, and each
        # must know it for what it is.
        self._wake = b"wake:" + os.urandom(16) if _owner is None else _owner._wake
        self._on_signal: list = []  # what else a signal wakes (a host's main thread)
        self._cond = threading.Condition()
        self._deadline: float | None = None  # of the current recv, for the waker
        self._waker_until: float | None = None  # what the waker sleeps towards
        self._waker: threading.Thread | None = None
        self._closed = False
        self._signals = _SignalWaker.install(self._signalled) if _owner is None else None

    @classmethod
    def open(cls, conf: zenoh.Config, wait: float = 0.0) -> ZenohBus:
        return cls(open_session(conf, wait))

    def share(self) -> ZenohBus:
        """A bus of its own (declarations, mailbox, waits) over this bus's session, for one
        agent of a host: its ``close`` undeclares what it declared and leaves the session
        open; this bus's ``close`` closes the session."""
        return ZenohBus(self.session, _owner=self)

    def wake_on_signal(self, wake) -> None:
        """Call ``wake`` too when a signal comes (a host's main thread waits on its agents'
        threads, not on a channel)."""
        self._on_signal.append(wake)

    def _signalled(self) -> None:
        self._wake_blocked()
        for wake in self._on_signal:
            wake()

    # --- declarations ---------------------------------------------------------------------

    def publisher(self, key: str, *, express: bool = False,
                  remote_only: bool = False) -> _Publisher:
        pub = self.session.declare_publisher(
            key, express=express, congestion_control=CongestionControl.BLOCK,
            allowed_destination=Locality.REMOTE if remote_only else Locality.ANY)
        self._declared.append(pub)
        return _Publisher(pub)

    def channel(self, key: str) -> _Channel:
        sub = self.session.declare_subscriber(key, FifoChannel(CHANNEL_CAPACITY))
        self._declared.append(sub)
        return _Channel(key, sub)

    def listen(self, key: str, tag: str) -> None:
        def handler(sample: zenoh.Sample) -> None:
            self._post(Event(tag, str(sample.key_expr), sample.payload.to_bytes()))

        self._declared.append(self.session.declare_subscriber(key, handler))

    def watch(self, key: str, tag: str) -> None:
        def handler(sample: zenoh.Sample) -> None:
            self._post(Event(tag, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

        self._declared.append(
            self.session.liveliness().declare_subscriber(key, handler, history=True))

    def token(self, key: str) -> object:
        tok = self.session.liveliness().declare_token(key)
        self._declared.append(tok)
        return tok

    def serve(self, key: str, payload: bytes) -> None:
        self._declared.append(
            self.session.declare_queryable(key, lambda query: query.reply(key, payload)))

    def query(self, key: str, timeout: float) -> list[bytes | str]:
        out: list[bytes | str] = []
        for reply in self.session.get(key, timeout=timeout):
            if reply.ok is not None:
                out.append(reply.ok.payload.to_bytes())
            else:
                out.append(f"an error reply: {reply.err.payload.to_string()}")
        return out

    def present(self, key: str, timeout: float) -> list[str]:
        """The keys of the liveliness tokens declared now on ``key`` (a key expression)."""
        return [str(reply.ok.key_expr) for reply in
                self.session.liveliness().get(key, timeout=timeout) if reply.ok is not None]

    # --- receiving ------------------------------------------------------------------------

    def try_recv(self, channel: _Channel) -> tuple[str, bytes] | None:
        while (sample := channel.sub.try_recv()) is not None:
            data = sample.payload.to_bytes()
            if data != self._wake:
                return str(sample.key_expr), data
        return None

    def recv(self, channel: _Channel, timeout: float | None = None) -> tuple[str, bytes] | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            self._blocked = channel.key
            if self._mailbox:  # after setting _blocked, so that no event is missed
                self._blocked = None
                return None
            self._arm(deadline)
            sample = channel.sub.recv()
            self._blocked = None
            data = sample.payload.to_bytes()
            if data != self._wake:
                return str(sample.key_expr), data
            if self._mailbox or (deadline is not None and time.monotonic() >= deadline):
                return None

    def events(self) -> list[Event]:
        out = []
        while self._mailbox:
            out.append(self._mailbox.popleft())
        return out

    def _post(self, event: Event) -> None:
        self._mailbox.append(event)
        self._wake_blocked()

    def _wake_blocked(self) -> None:
        key = self._blocked  # read once: the loop may change it meanwhile
        if key is not None:
            try:
                self.session.put(key, self._wake, allowed_destination=Locality.SESSION_LOCAL)
            except Exception:  # the session is closing: nobody waits any more
                pass

    def _arm(self, deadline: float | None) -> None:
        if deadline is None:
            self._deadline = None  # the waker wakes at its old time, finds nothing, sleeps on
            return
        with self._cond:
            self._deadline = deadline
            if self._waker is None:
                self._waker = threading.Thread(target=self._wake_loop, name="bus-waker",
                                               daemon=True)
                self._waker.start()
            elif self._waker_until is None or deadline < self._waker_until:
                self._cond.notify()

    def _wake_loop(self) -> None:
        with self._cond:
            while not self._closed:
                d = self._deadline
                if d is None:
                    self._waker_until = None
                    self._cond.wait()
                    continue
                left = d - time.monotonic()
                if left > 0:
                    self._waker_until = d
                    self._cond.wait(left)
                    continue
                self._deadline = None
                self._wake_blocked()

    # --- the end --------------------------------------------------------------------------

    def close(self) -> None:
        """Close the session, whole: a signal that comes meanwhile is handled after it (a
        close cut half-way left threads behind that kept the process from ending:
        agent/lifeline.py ``signals_deferred``)."""
        with signals_deferred():
            with self._cond:
                if self._closed:  # closed before: nothing more to do (the fds are not ours)
                    return
                self._closed = True
                self._cond.notify()
            if self._signals is not None:
                self._signals, signals = None, self._signals
                signals.remove()
            undeclare_all(self._declared)
            if self._owner is not None:
                return  # the session is the host's, which closes it
            try:
                self.session.close()
            except Exception:  # closed already
                pass
