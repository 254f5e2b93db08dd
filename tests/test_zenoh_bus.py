"""The Zenoh implementation of the bus, on real sessions on loopback: what the loops rely on
(an event ends a blocked wait, a deadline ends it, only the bus's own wake-up is not data)."""

from __future__ import annotations

import threading
import time

import pytest

from agent.zenoh_bus import ZenohBus, free_port, loopback, make_config

from .loops import Loop


@pytest.fixture
def buses():
    endpoint = loopback(free_port())
    server = ZenohBus.open(make_config("peer", listen=[endpoint]))
    client = ZenohBus.open(make_config("client", connect=[endpoint]), wait=5.0)
    try:
        yield server, client
    finally:
        client.close()
        server.close()


def _wait_matching(pub, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not pub.has_subscribers():
        assert time.monotonic() < deadline, "no subscriber matched"
        time.sleep(0.01)


def test_a_control_event_ends_a_wait_on_a_channel(buses):
    """The loop blocks in a FIFO channel; a status that comes by a callback must still end
    its wait (else an agent would hang when the world ends a run)."""
    server, client = buses
    ch = client.channel("t/sense/1")
    client.listen("t/status", "status")
    pub = server.publisher("t/status")
    _wait_matching(pub)
    loop = Loop(lambda: client.recv(ch))
    time.sleep(0.2)  # let it block (if it returned already, the join below fails anyway)
    assert loop.running
    pub.put(b"error")
    assert loop.join() is None
    assert [(e.tag, e.data) for e in client.events()] == [("status", b"error")]


def test_a_deadline_ends_a_wait_and_data_still_comes_through(buses):
    server, client = buses
    ch = client.channel("t/sense/1")
    start = time.monotonic()
    assert client.recv(ch, timeout=0.3) is None
    assert time.monotonic() - start >= 0.3
    pub = server.publisher("t/sense/1")
    _wait_matching(pub)
    threading.Timer(0.1, pub.put, args=(b"data",)).start()
    assert client.recv(ch, timeout=5.0) == ("t/sense/1", b"data")


def test_only_the_bus_s_own_wake_up_is_skipped(buses):
    """Empty or wake-like payloads from elsewhere are data (so garbage is still counted)."""
    server, client = buses
    ch = client.channel("t/sense/1")
    pub = server.publisher("t/sense/1")
    _wait_matching(pub)
    for payload in (b"", b"wake:", b"wake:" + b"\x00" * 16, b"last"):
        pub.put(payload)
    got = [client.recv(ch, timeout=5.0) for _ in range(4)]
    assert [g[1] for g in got] == [b"", b"wake:", b"wake:" + b"\x00" * 16, b"last"]


def test_tokens_are_watched_with_their_history_and_queries_answered(buses):
    server, client = buses
    server.token("t/alive/world")
    server.serve("t/params", b"spec")
    client.watch("t/alive/*", "alive")
    deadline = time.monotonic() + 5
    events = []
    while not events and time.monotonic() < deadline:
        time.sleep(0.01)
        events = client.events()
    assert [(e.key, e.data) for e in events] == [("t/alive/world", True)]
    assert client.query("t/params", timeout=2.0) == [b"spec"]


class _Signalled(Exception):
    pass


def test_a_signal_ends_a_wait_on_a_channel():
    """A loop blocked in a channel with a long deadline hears a signal: its Python handler
    runs (here it raises; SIGTERM's unwinds the process) and the wait ends, and the bus
    still works after it. (zenoh-python's recv looks for signals itself every 100 ms or so:
    that the bus hears them at once is the next test's, how fast bench/bench_teardown.py's.)"""
    import os
    import signal

    def handler(signum, frame):
        raise _Signalled

    old = signal.signal(signal.SIGUSR2, handler)
    bus = ZenohBus.open(make_config("peer", listen=[loopback(free_port())]))
    try:
        ch = bus.channel("t/sense/1")

        def signal_when_blocked():
            while bus._blocked is None:  # noqa: SLF001 (the loop is inside Zenoh's recv)
                time.sleep(0.005)
            time.sleep(0.05)  # well inside recv, not just before it
            os.kill(os.getpid(), signal.SIGUSR2)

        threading.Thread(target=signal_when_blocked, daemon=True).start()
        with pytest.raises(_Signalled):
            bus.recv(ch, timeout=30.0)
        assert bus.recv(ch, timeout=0.05) is None
    finally:
        bus.close()
        signal.signal(signal.SIGUSR2, old)


def test_the_bus_hears_signals_through_the_wake_up_fd_and_gives_it_back():
    """While a bus is open in the main thread it holds the interpreter's wake-up fd, and a
    signal with a Python handler reaches its waker, which wakes the loop; closed (twice: the
    second does nothing), the bus gives the fd back and closes nothing of anyone else's."""
    import os
    import signal

    from agent.zenoh_bus import _SignalWaker

    woken = threading.Event()
    real = _SignalWaker.install
    old = signal.signal(signal.SIGUSR2, lambda signum, frame: None)
    bus = None
    try:
        _SignalWaker.install = classmethod(  # the bus's own, and a note that it was called
            lambda cls, wake: real(lambda: (woken.set(), wake())))
        bus = ZenohBus.open(make_config("peer", listen=[loopback(free_port())]))
        held = signal.set_wakeup_fd(-1)
        signal.set_wakeup_fd(held)
        assert held != -1, "the bus did not take the wake-up fd: a signal waits for Zenoh"
        os.kill(os.getpid(), signal.SIGUSR2)
        assert woken.wait(10.0), "the signal did not reach the bus's waker"
        bus.close()
        assert signal.set_wakeup_fd(-1) == -1  # given back
        r, w = os.pipe()  # likely the numbers the bus's pipe had
        try:
            bus.close()
            os.write(w, b"x")  # still ours after a second close
            assert os.read(r, 1) == b"x"
        finally:
            os.close(r)
            os.close(w)
    finally:
        _SignalWaker.install = real
        if bus is not None:
            bus.close()
        signal.signal(signal.SIGUSR2, old)
