"""The recorder process: subscribes to every key of a run and writes one MCAP file."""

from __future__ import annotations

import queue
import sys
import time
from pathlib import Path

import zenoh

from agent.bus import open_session, undeclare_all
from agent.node import fetch_params
from agent.protocol import Keys, ProtocolError, Status
from tools.recorder import LogWriter


class RecorderError(RuntimeError):
    pass


def run_recorder(run: str, conf: zenoh.Config, out: str | Path, *,
                 scenario_file: str | None = None, overwrite: bool = False,
                 wait: float = 30.0) -> dict:
    """Record run ``run`` until the world says it is done (or leaves); returns the counts."""
    from world import scenario as scenario_mod

    keys = Keys(run)
    session = open_session(conf, wait)
    writer = None
    declared: list = []
    try:
        try:
            data, info = fetch_params(session, keys, wait)
        except Exception as exc:
            raise RecorderError(str(exc)) from None
        try:
            sc = scenario_mod.from_dict(data, where="scenario from the world")
        except scenario_mod.ScenarioError as exc:
            raise RecorderError(str(exc)) from None
        writer = LogWriter(out, sc, run=run, mode=info.get("mode", "?"),
                           scenario_file=scenario_file, overwrite=overwrite,
                           time_origin_ns=info.get("time_origin_ns"))  # the world's clock
        events: queue.Queue = queue.Queue()
        declared.append(session.declare_subscriber(
            keys.everything,
            lambda s: events.put((str(s.key_expr), s.payload.to_bytes(), time.time_ns()))))
        declared.append(session.liveliness().declare_subscriber(
            keys.world_alive,
            lambda s: events.put(("", b"", -1 if s.kind == zenoh.SampleKind.DELETE else 0)),
            history=True))
        declared.append(session.liveliness().declare_token(keys.recorder_ready))
        try:
            _record(writer, events, keys, sc.steps)
        except KeyboardInterrupt:
            # Ctrl-C or SIGTERM: keep what has already arrived, then finish the file.
            while True:
                try:
                    key, payload, recv = events.get_nowait()
                except queue.Empty:
                    break
                if key:
                    writer.wire(key, payload, recv)
            raise
        return writer.close()
    finally:
        if writer is not None and not writer.closed:
            writer.close()  # Ctrl-C, SIGTERM, an error: the file is still finished properly
        undeclare_all(declared)
        session.close()


def _record(writer: LogWriter, events: queue.Queue, keys: Keys, steps: int) -> None:
    """Write what arrives until the world is done (and its last state is in) or gone."""
    done_at = None
    final_seen = False
    while True:
        if done_at is not None and (final_seen or time.monotonic() - done_at > 2.0) \
                and events.empty():
            break
        try:
            key, payload, recv = events.get(timeout=0.5)
        except queue.Empty:
            continue
        if key == "":
            if recv < 0 and done_at is None:  # the world left
                done_at = time.monotonic()
            continue
        writer.wire(key, payload, recv)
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


def main_line(stats: dict) -> None:
    import json

    print(json.dumps({"event": "recorded", **stats}), flush=True)
    print(f"recorder: wrote {stats['messages']} messages ({stats['bytes']} bytes) to "
          f"{stats['path']}", file=sys.stderr)
