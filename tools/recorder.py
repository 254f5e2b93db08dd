"""Recording a run to MCAP: what crossed Zenoh, plus a 3D scene and per-step diagnostics.

``LogWriter`` turns wire messages into a Foxglove-ready MCAP file; it does not care where
they come from. The recorder process (``run_recorder``) feeds it from a Zenoh subscription to
every key of a run; ``formation simulate --record`` feeds it from the reference simulator's
tap, so both kinds of run give the same channels.

Channels:
- one per wire key (``formation/<run>/sense/3`` ...), JSON with a JSON Schema
  (tools/log_schema.py); log_time is the message's sim time, publish_time the wall-clock time
  it was received;
- ``/scene``: foxglove.SceneUpdate (protobuf, foxglove-sdk), every ``scene_period`` of sim
  time;
- ``/diagnostics``: formation.Diagnostics (JSON), every step;
- ``_undecoded/<key>``: any payload that is not a message of the protocol, raw.

Safety: the file is opened in exclusive mode unless overwriting was asked for; a chunk is
closed and flushed to disk at least every second of sim time, so a recorder killed outright
loses at most its last chunk; ``close`` writes the summary and index.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from agent.protocol import CommandMsg, ProtocolError, Status, WorldState
from tools import log_schema
from tools.scene import SceneBuilder
from world.metrics import pairwise_distances
from world.scenario import Scenario, formation_offsets, laplacian

SCENE_TOPIC = "/scene"
DIAGNOSTICS_TOPIC = "/diagnostics"
UNDECODED_PREFIX = "_undecoded/"
META_NAME = "formation-lab"
CHUNK_SIM_SECONDS = 1.0


class LogExists(FileExistsError):
    pass


def ns(t: float) -> int:
    return int(round(t * 1e9))


class LogWriter:
    def __init__(self, path: str | Path, scenario: Scenario, *, run: str, mode: str,
                 scenario_file: str | Path | None = None, overwrite: bool = False,
                 scene_period: float = 0.1, extra_meta: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.stream = open(self.path, "wb" if overwrite else "xb")  # noqa: SIM115
        except FileExistsError:
            raise LogExists(f"{self.path}: a log is already there") from None
        self.sc = scenario
        self.writer = Writer(self.stream, chunk_size=4 * 1024 * 1024,
                             compression=CompressionType.ZSTD)
        self.writer.start(profile="", library="formation-lab")
        self.schema_ids: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.undecoded = 0
        self.now = 0.0  # sim time of the newest message with one
        self.last_flush = 0.0
        self.scene = SceneBuilder(scenario)
        self.scene_every = max(1, int(round(scene_period / scenario.dt)))
        self.lap, self.c = laplacian(scenario), formation_offsets(scenario)
        self.cmds: dict[int, dict[int, CommandMsg]] = {}  # step -> agent -> command
        self.pending: WorldState | None = None  # waits for the next one: its commands are in
        self.closed = False
        from importlib.metadata import PackageNotFoundError, version

        try:
            software = version("formation-lab")
        except PackageNotFoundError:
            software = "unknown"
        meta = {
            "scenario": json.dumps(dict(scenario.resolved)),
            "scenario_name": scenario.name,
            "software_version": software,
            "mode": mode,
            "run": run,
            "seed": str(scenario.seed),
            "latency": json.dumps(scenario.latency.to_dict()),
            "host": os.uname().nodename,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            **(extra_meta or {}),
        }
        self.writer.add_metadata(META_NAME, meta)
        if scenario_file is not None:
            try:
                data = Path(scenario_file).read_bytes()
                self.writer.add_attachment(create_time=time.time_ns(), log_time=0,
                                           name=Path(scenario_file).name,
                                           media_type="application/toml", data=data)
            except OSError:
                pass

    # --- channels -------------------------------------------------------------------------

    def _schema(self, name: str) -> int:
        if name not in self.schema_ids:
            if name == "foxglove.SceneUpdate":
                from foxglove.messages import SceneUpdate

                s = SceneUpdate.get_schema()
                sid = self.writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
            else:
                sid = self.writer.register_schema(
                    name=name, encoding="jsonschema",
                    data=json.dumps(log_schema.SCHEMAS[name]).encode())
            self.schema_ids[name] = sid
        return self.schema_ids[name]

    def _channel(self, topic: str, schema: str | None, encoding: str) -> int:
        key = f"{topic}\0{schema}"
        if key not in self.channels:
            sid = self._schema(schema) if schema else 0
            self.channels[key] = self.writer.register_channel(
                topic=topic, message_encoding=encoding, schema_id=sid)
        return self.channels[key]

    def _write(self, topic: str, schema: str | None, encoding: str, data: bytes, t: float,
               recv_ns: int) -> None:
        cid = self._channel(topic, schema, encoding)
        self.writer.add_message(channel_id=cid, log_time=ns(t), data=data,
                                publish_time=recv_ns, sequence=self.counts.get(topic, 0))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    # --- messages -------------------------------------------------------------------------

    def wire(self, key: str, payload: bytes, recv_ns: int | None = None) -> None:
        """One message as it came off Zenoh on ``key``."""
        recv_ns = time.time_ns() if recv_ns is None else recv_ns
        try:
            msg = log_schema.decode(payload)
        except ProtocolError:
            self.undecoded += 1
            self._write(UNDECODED_PREFIX + key, None, "application/octet-stream", payload,
                        self.now, recv_ns)
            return
        t = self._sim_time(msg)
        if t is not None:
            self.now = max(self.now, t)
        schema = log_schema.KIND_SCHEMA[payload[3]]
        self._write(key, schema, "json", log_schema.dumps(log_schema.to_json(msg)),
                    self.now if t is None else t, recv_ns)
        if isinstance(msg, CommandMsg):
            self.cmds.setdefault(msg.step, {})[msg.agent] = msg
        elif isinstance(msg, WorldState):
            if self.pending is not None and msg.step > self.pending.step:
                self._derived(self.pending, recv_ns)
            self.pending = msg
        if self.now - self.last_flush >= CHUNK_SIM_SECONDS:
            self.flush()

    def _sim_time(self, msg) -> float | None:
        if hasattr(msg, "t"):
            return msg.t
        if isinstance(msg, Status) or not hasattr(msg, "step"):
            return None
        return msg.step * self.sc.dt

    def _derived(self, st: WorldState, recv_ns: int) -> None:
        """Diagnostics (every step) and the scene (every few steps) for one world state."""
        ids = self.sc.ids
        z = np.array([a.z for a in st.agents])
        cmds = self.cmds.pop(st.step, {})
        pairs = sorted({(min(a, j), max(a, j)) for a, c in cmds.items() for j in c.active})
        amax = sorted(a for a, c in cmds.items() if c.amax)
        dist = pairwise_distances(z[None])[0]
        if dist.size:
            q = int(np.argmin(dist))
            iu, ju = np.triu_indices(len(ids), k=1)
            dmin, pair = float(dist[q]), [ids[iu[q]], ids[ju[q]]]
        else:
            dmin, pair = None, None
        err = self.lap @ z - self.c
        diag = {"step": st.step, "t": st.t, "min_distance": dmin, "min_distance_pair": pair,
                "formation_error": float(np.max(np.abs(err))) if err.size else 0.0,
                "active_pairs": [list(p) for p in pairs], "n_active_pairs": len(pairs),
                "amax_agents": amax, "amax_acted": bool(amax)}
        self._write(DIAGNOSTICS_TOPIC, "formation.Diagnostics", "json",
                    log_schema.dumps(diag), st.t, recv_ns)
        if st.step % self.scene_every == 0 or st.step >= self.sc.steps:
            scene = self.scene.update(st.t, z.tolist(), pairs).encode()
            self._write(SCENE_TOPIC, "foxglove.SceneUpdate", "protobuf", scene, st.t, recv_ns)

    def flush(self) -> None:
        """Close the chunk in progress and push it to disk."""
        self.writer.flush()
        try:
            os.fsync(self.stream.fileno())
        except OSError:
            pass
        self.last_flush = self.now

    def close(self) -> dict[str, Any]:
        """Write what is pending, the summary and the index; returns the counts."""
        if self.closed:
            return self.stats()
        if self.pending is not None:
            self._derived(self.pending, time.time_ns())
            self.pending = None
        self.writer.finish()
        self.stream.close()
        self.closed = True
        return self.stats()

    def stats(self) -> dict[str, Any]:
        return {"path": str(self.path), "messages": sum(self.counts.values()),
                "undecoded": self.undecoded, "bytes": self._size()}

    def _size(self) -> int:
        try:
            return self.path.stat().st_size
        except OSError:
            return 0


def default_log_path(scenario_name: str, directory: str | Path = "runs") -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path(directory) / f"{scenario_name}-{stamp}.mcap"
