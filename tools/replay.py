"""``formation replay``: a recorded run back on Zenoh, at its recorded pace.

Every wire message of the log (tools.logread.wire_messages: the exact bytes that were on the
wire, in log-time order) is published again on its own key, one publisher per key (declared
when the key first appears, congestion control BLOCK, so nothing is dropped). Message n goes
out at ``start + (log_time_n - log_time_0) / speed`` on the monotonic clock, so the pace
follows sim time and does not drift however long the log is; a replay that cannot keep up
publishes as fast as it can and catches up.

The replay also answers the run's params query (``formation/<run>/params``) from the log's
metadata, with ``"replay": true`` in the run settings, so a consumer that needs the scenario
(``formation view``) gets it as it would from a world. It declares no liveliness token: agents
and worlds do not take it for a run they could join.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import zenoh
from mcap.exceptions import McapError

from agent.bus import open_session, undeclare_all
from agent.protocol import Keys, ProtocolError, encode_params
from tools import logread

WAIT_SUBSCRIBER = 30.0  # [s] --wait-subscriber gives up after this long


class ReplayError(RuntimeError):
    """The replay could not go on; str() is one line."""


class Replay:
    def __init__(self, path: str | Path, session: zenoh.Session, *, speed: float = 1.0,
                 progress: Callable[[float, float | None, int], None] | None = None) -> None:
        self.path = Path(path)
        self.log = logread.open_log(self.path)  # LogError if it is not a formation-lab log
        self.run = self.log.meta.get("run") or self.log.scenario.name
        try:
            self.keys = Keys(self.run)
        except ProtocolError as exc:
            raise logread.LogError(f"{self.path}: run id in its metadata: {exc}") from None
        self.session = session
        self.speed = speed
        self.progress = progress
        self.publishers: dict[str, zenoh.Publisher] = {}
        self.declared: list = []
        self.published = 0
        self.end_time = _end_time(self.path, logread.time_origin_ns(self.log.meta))
        self.params = encode_params(json.loads(self.log.meta["scenario"]),
                                    {"mode": self.log.meta.get("mode", "?"), "replay": True,
                                     "log": str(self.path), "time_origin_ns":
                                     logread.time_origin_ns(self.log.meta)})

    # --- Zenoh ----------------------------------------------------------------------------

    def declare(self) -> None:
        self.declared.append(self.session.declare_queryable(
            self.keys.params, lambda q: q.reply(self.keys.params, self.params)))

    def publisher(self, key: str) -> zenoh.Publisher:
        pub = self.publishers.get(key)
        if pub is None:
            pub = self.publishers[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK)
        return pub

    def close(self) -> None:
        undeclare_all([*self.declared, *self.publishers.values()])
        self.publishers.clear()
        self.declared.clear()

    def wait_subscriber(self, timeout: float = WAIT_SUBSCRIBER) -> None:
        """Block until a subscriber matches the log's first key (bounded)."""
        messages = self._messages()
        try:
            first = next(messages, None)
        finally:
            messages.close()
        if first is None:
            return
        pub = self.publisher(first[0])
        deadline = time.monotonic() + timeout
        while not pub.matching_status.matching:
            if time.monotonic() > deadline:
                raise ReplayError(f"no subscriber to {first[0]} within {timeout:g} s")
            time.sleep(0.01)

    # --- replay ---------------------------------------------------------------------------

    def _messages(self):
        try:
            yield from logread.wire_messages(self.path)
        except (McapError, ValueError, KeyError, TypeError, OSError, ProtocolError) as exc:
            raise logread.LogError(f"{self.path}: unreadable MCAP: {exc}") from None

    def play_once(self, lap: int = 1) -> int:
        """Publish the whole log once at its pace; return how many messages went out."""
        start = time.monotonic()
        t0: int | None = None
        count = 0
        shown = 0.0
        messages = self._messages()
        try:
            for key, payload, log_time in messages:
                if t0 is None:
                    t0 = log_time
                due = start + (log_time - t0) / 1e9 / self.speed
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                self.publisher(key).put(payload)
                count += 1
                if self.progress is not None and time.monotonic() - shown > 0.1:
                    shown = time.monotonic()
                    self.progress(log_time / 1e9, self.end_time, lap)
        finally:
            messages.close()
        self.published += count
        if self.progress is not None and t0 is not None:
            self.progress(self.end_time or 0.0, self.end_time, lap)
        return count


def _end_time(path: Path, origin_ns: int = 0) -> float | None:
    """The log's last sim time in seconds, from its summary (None without one)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except (McapError, ValueError, OSError):
        return None
    if summary is None or summary.statistics is None:
        return None
    return (summary.statistics.message_end_time - origin_ns) / 1e9


def terminal_progress() -> Callable[[float, float | None, int], None] | None:
    """A progress line on stderr when it is a terminal, else None."""
    if not sys.stderr.isatty():
        return None

    def show(t: float, end: float | None, lap: int) -> None:
        total = f" / {end:.2f} s" if end is not None else " s"
        print(f"\rreplay: t = {t:7.2f}{total}" + (f"  (pass {lap})" if lap > 1 else "")
              + "\x1b[K", end="", file=sys.stderr, flush=True)

    return show


def run_replay(path: str | Path, conf: zenoh.Config, *, speed: float = 1.0, loop: bool = False,
               wait_subscriber: bool = False, where: str = "") -> dict:
    """Replay a log; returns counts. LogError for a bad log, ReplayError, BusError."""
    logread.open_log(path)  # a bad file is reported before any session is opened
    progress = terminal_progress()
    session = open_session(conf)
    replay = None
    try:
        replay = Replay(path, session, speed=speed, progress=progress)
        replay.declare()
        print(f"replay: run '{replay.run}' from {replay.path} at {speed:g}x"
              + (", looping" if loop else "") + (f", {where}" if where else ""),
              file=sys.stderr, flush=True)
        if wait_subscriber:
            replay.wait_subscriber()
        lap = 1
        while True:
            replay.play_once(lap)
            if not loop:
                break
            lap += 1
        if progress is not None:
            print(file=sys.stderr)
        return {"run": replay.run, "messages": replay.published, "keys": len(replay.publishers),
                "passes": lap}
    finally:
        if replay is not None:
            replay.close()
        session.close()
