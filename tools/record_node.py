"""The recorder process: subscribes to every key of a run and writes one MCAP file."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from agent.bus import Bus
from agent.discovery import NoWorld, fetch_params
from agent.errors import FormationError
from agent.protocol import Keys, ProtocolError, Report, Status
from tools.recorder import LogWriter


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
    try:
        channel = bus.channel(keys.everything)
        bus.watch(keys.world_alive, "world")
        bus.token(keys.recorder_ready)
        try:
            _record(bus, channel, writer, keys, sc.n, sc.steps)
        except KeyboardInterrupt:
            # Ctrl-C or SIGTERM: keep what has already arrived, then finish the file.
            while (got := bus.try_recv(channel)) is not None:
                writer.wire(*got)
            raise
        return writer.close()
    finally:
        if not writer.closed:
            writer.close()  # Ctrl-C, SIGTERM, an error: the file is still finished properly


def _record(bus: Bus, channel, writer: LogWriter, keys: Keys, n: int, steps: int) -> None:
    """Write what arrives until the world is done, its last state is in and every agent's
    report (or 2 s after the world was done or gone)."""
    done_at = None
    final_seen = False
    reports: set[str] = set()
    report_prefix = keys.report("")
    while True:
        complete = final_seen and len(reports) >= n
        if done_at is not None and complete:
            while (rest := bus.try_recv(channel)) is not None:
                writer.wire(*rest)
            return
        got = bus.recv(channel, timeout=0.5)
        for ev in bus.events():
            if ev.tag == "world" and not ev.data and done_at is None:  # the world left
                done_at = time.monotonic()
        if got is None:
            if done_at is not None and time.monotonic() - done_at > 2.0:
                return
            continue
        key, payload = got
        writer.wire(key, payload)
        if key == keys.status:
            try:
                st = Status.decode(payload)
            except ProtocolError:
                continue
            if st.state in ("done", "error") and done_at is None:
                done_at = time.monotonic()
        elif key == keys.state and writer.pending is not None \
                and writer.pending.step >= steps:
            final_seen = True
        elif key.startswith(report_prefix):
            try:
                if Report.decode(payload).final:  # realtime agents report every second too
                    reports.add(key)
            except ProtocolError:
                continue


def main_line(stats: dict) -> None:
    try:
        print(json.dumps({"event": "recorded", **stats}), flush=True)
    except BrokenPipeError:  # nobody reads it any more (the launcher is gone)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    print(f"recorder: wrote {stats['messages']} messages ({stats['bytes']} bytes) to "
          f"{stats['path']}", file=sys.stderr)
