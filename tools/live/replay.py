"""``formation replay``: a recorded run back on Zenoh, at its recorded pace.

Every wire message of the log (tools.log.reader.wire_messages: the exact bytes that were on the
wire, in log-time order; only messages of the run, as every receiver of the run took them:
what the recorder refused, on ``/rejected``, is not replayed) is published again on its own
key, one publisher per key (declared when the key first appears, congestion control BLOCK, so
nothing is dropped). Message n goes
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

from agent.bus import Bus, Publisher
from agent.errors import FormationError
from agent.protocol import Keys, ProtocolError, encode_params
from agent.zenoh_bus import ZenohBus
from tools.log import reader as logread

WAIT_SUBSCRIBER = 30.0  # [s] --wait-subscriber gives up after this long


class ReplayError(FormationError, RuntimeError):
    """The replay could not go on; str() is one line."""


class Replay:
    def __init__(self, path: str | Path, bus: Bus, *, speed: float = 1.0,
                 progress: Callable[[float, float | None, int], None] | None = None) -> None:
        self.path = Path(path)
        self.log = logread.open_log(self.path)  # LogError if it is not a formation-lab log
        self.run = self.log.meta.get("run") or self.log.scenario.name
        try:
            self.keys = Keys(self.run)
        except ProtocolError as exc:
            raise logread.LogError(f"{self.path}: run id in its metadata: {exc}") from None
        self.bus = bus
        self.speed = speed
        self.progress = progress
        self.publishers: dict[str, Publisher] = {}
        self.published = 0
        origin = logread.time_origin_ns(self.log.meta)
        end = self.log.recovery.end_time
        self.end_time = None if end is None else end - origin / 1e9  # in sim time
        self.params = encode_params(self.log.scenario.run_spec(),
                                    json.loads(self.log.meta["scenario"]),
                                    {"mode": self.log.meta.get("mode", "?"), "replay": True,
                                     "log": str(self.path), "time_origin_ns": origin})

    # --- the bus --------------------------------------------------------------------------

    def declare(self) -> None:
        self.bus.serve(self.keys.params, self.params)

    def publisher(self, key: str) -> Publisher:
        pub = self.publishers.get(key)
        if pub is None:
            pub = self.publishers[key] = self.bus.publisher(key)
        return pub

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
        while not pub.has_subscribers():
            if time.monotonic() > deadline:
                raise ReplayError(f"no subscriber to {first[0]} within {timeout:g} s")
            time.sleep(0.01)

    # --- replay ---------------------------------------------------------------------------

    def _messages(self):
        try:
            yield from logread.wire_messages(self.log)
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


def run_replay(path: str | Path, conf: zenoh.Config, *, speed: float = 1.0, loop: bool = False,
               wait_subscriber: bool = False, where: str = "") -> dict:
    """Replay a log; returns counts. LogError for a bad log, ReplayError, BusError."""
    from tools.progress import bar

    log = logread.open_log(path)  # a bad file is reported before any session is opened
    if not log.recovery.topic_count(("formation/",)):
        raise logread.LogError(f"{path}: not one wire message could be read; the file is "
                               f"{log.recovery.describe()}")
    for w in logread.warnings(log):
        print(f"formation: warning: {w}", file=sys.stderr, flush=True)
    bus = ZenohBus.open(conf)
    try:
        replay = Replay(path, bus, speed=speed)
        replay.declare()
        print(f"replay: run '{replay.run}' from {replay.path} at {speed:g}x"
              + (", looping" if loop else "") + (f", {where}" if where else ""),
              file=sys.stderr, flush=True)
        if wait_subscriber:
            replay.wait_subscriber()
        lap = 1
        with bar(replay.end_time, "replay", "s") as b:
            shown = {"lap": 1}

            def progress(t: float, end: float | None, lap: int) -> None:
                if lap != shown["lap"]:
                    shown["lap"] = lap
                    b.reset(total=end)
                    b.set_description(f"replay (pass {lap})", refresh=False)
                b.update(t - b.n)

            replay.progress = progress
            while True:
                replay.play_once(lap)
                if not loop:
                    break
                lap += 1
        return {"run": replay.run, "messages": replay.published, "keys": len(replay.publishers),
                "passes": lap}
    finally:
        bus.close()
