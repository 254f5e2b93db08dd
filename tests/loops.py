"""Helpers for unit tests of the real process loops on the in-memory bus: a loop runs in a
thread of the test process, and the test plays the rest of the run by hand."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from agent.bus import Bus

WAIT = 5.0  # [s] nothing a test waits for takes this long unless something is broken


class Loop:
    """``target()`` in a daemon thread: its return value or exception, and its log lines."""

    def __init__(self, target: Callable[[], object]) -> None:
        self.result: list = []
        self.error: list[BaseException] = []

        def body() -> None:
            try:
                self.result.append(target())
            except BaseException as exc:  # handed to the test
                self.error.append(exc)

        self.thread = threading.Thread(target=body, daemon=True)
        self.thread.start()

    def join(self, timeout: float = WAIT):
        """The loop's return value; raises what it raised; fails if it is still running."""
        self.thread.join(timeout)
        assert not self.thread.is_alive(), f"the loop did not end within {timeout} s"
        if self.error:
            raise self.error[0]
        return self.result[0]

    @property
    def running(self) -> bool:
        return self.thread.is_alive()


def expect(bus: Bus, channel, timeout: float = WAIT) -> tuple[str, bytes]:
    """The next sample of ``channel``; fails if none comes in time."""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        got = bus.recv(channel, left)
        if got is not None:
            return got
        bus.events()
    raise AssertionError(f"nothing on {channel.key} within {timeout} s")


def nothing(bus: Bus, channel, within: float = 0.2) -> None:
    """Fails if a sample comes on ``channel`` within ``within`` seconds."""
    got = bus.recv(channel, within)
    assert got is None, f"unexpected {got}"


def until(predicate: Callable[[], object], what: str, timeout: float = WAIT):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.005)
    raise AssertionError(f"timed out waiting for {what}")
