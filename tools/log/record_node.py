"""The recorder process: subscribes to every key of a run and writes one MCAP file."""

from __future__ import annotations

import collections
import json
import os
import sys
import time
from pathlib import Path

from agent.bus import Bus
from agent.discovery import NoWorld, fetch_params
from agent.errors import FormationError
from agent.lifeline import signals_deferred
from agent.protocol import Keys, Report, Status, WorldState
from tools.log.recorder import LogWriter


class RecorderError(FormationError, RuntimeError):
    """The recorder cannot record the run; str() is one line."""


def run_recorder(run: str, bus: Bus, out: str | Path, *, scenario_file: str | None = None,
                 overwrite: bool = False, wait: float = 30.0) -> dict:
    """Record run ``run`` until the world says it is done (or leaves); returns the counts."""
    from world import scenario as scenario_mod

    keys = Keys(run)
    try:
        params = fetch_params(bus, keys, wait)
        sc = scenario_mod.from_dict(params.scenario, where="scenario from the world")
    except (NoWorld, scenario_mod.ScenarioError) as exc:
        raise RecorderError(str(exc)) from exc
    writer = LogWriter(out, sc, run=run, mode=params.run.get("mode", "?"),
                       scenario_file=scenario_file, overwrite=overwrite,
                       time_origin_ns=params.run.get("time_origin_ns"))  # the world's clock
    interrupted = False
    try:
        channel = bus.channel(keys.everything)
        bus.watch(keys.world_alive, "world")
        bus.token(keys.recorder_ready)
        rec = _Recording(bus, channel, writer, keys, sc.n, sc.steps)
        try:
            rec.run()
        except KeyboardInterrupt:
            interrupted = True
            raise
    finally:
        with signals_deferred():  # a second signal (the launcher's end) waits for the file
            if interrupted:
                rec.flush()  # keep what has already arrived, then finish the file
            counts = writer.close()  # Ctrl-C, SIGTERM, an error: the file is still finished
    return {**counts, "most_behind": rec.most_behind}

SLICE = 256  # messages written between two emptyings of the bus channel


class _Recording:
    """What arrives, written until the world is done, its last state is in and every
    agent's final report (or 2 s after the world was done or gone).

    The channel is emptied into ``backlog`` (plain bytes) every ``SLICE`` messages written: a
    sample left queued in Zenoh holds kilobytes of its receive buffers (measured: 7 KB for a
    200-byte message sent alone), so a recorder that fell behind in a realtime run grew by
    gigabytes; the same backlog as bytes costs what the messages weigh."""

    def __init__(self, bus: Bus, channel, writer: LogWriter, keys: Keys, n: int,
                 steps: int) -> None:
        self.bus, self.channel, self.writer, self.keys = bus, channel, writer, keys
        self.n, self.steps = n, steps
        self.backlog: collections.deque[tuple[str, bytes]] = collections.deque()
        self.done_at: float | None = None
        self.final_seen = False
        self.reports: set[str] = set()
        self.most_behind = 0  # the largest backlog, in messages

    def run(self) -> None:
        while True:
            self.take()
            if not self.backlog:
                if self.done_at is not None and self.final_seen and len(self.reports) >= self.n:
                    return
                got = self.bus.recv(self.channel, timeout=0.5)
                self.events()
                if got is None:
                    if self.done_at is not None and time.monotonic() - self.done_at > 2.0:
                        return
                    continue
                self.backlog.append(got)
            self.most_behind = max(self.most_behind, len(self.backlog))
            for _ in range(min(SLICE, len(self.backlog))):
                self.write(*self.backlog.popleft())
            self.events()

    def take(self) -> None:
        while (got := self.bus.try_recv(self.channel)) is not None:
            self.backlog.append(got)

    def flush(self) -> None:
        """Ctrl-C or SIGTERM: write what has already arrived."""
        self.take()
        while self.backlog:
            self.writer.wire(*self.backlog.popleft())

    def events(self) -> None:
        for ev in self.bus.events():
            if ev.tag == "world" and not ev.data and self.done_at is None:  # the world left
                self.done_at = time.monotonic()

    def write(self, key: str, payload: bytes) -> None:
        writer = self.writer
        msg = writer.wire(key, payload)  # None: not a message of the run (logged apart)
        if isinstance(msg, Status):
            if msg.state in ("done", "error") and self.done_at is None:
                self.done_at = time.monotonic()
        elif isinstance(msg, WorldState) and writer.pending is not None \
                and writer.pending.step >= self.steps:
            self.final_seen = True
        elif isinstance(msg, Report) and msg.final:  # realtime agents report every second too
            self.reports.add(key)


def main_line(stats: dict) -> None:
    try:
        print(json.dumps({"event": "recorded", **stats}), flush=True)
    except BrokenPipeError:  # nobody reads it any more (the launcher is gone)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    print(f"recorder: wrote {stats['messages']} messages ({stats['bytes']} bytes) to "
          f"{stats['path']}", file=sys.stderr)
