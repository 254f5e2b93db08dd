"""Recording a run to MCAP: what crossed Zenoh, plus a 3D scene and per-step diagnostics.

``Transcriber`` turns wire messages into channels; ``LogWriter`` sends them to an MCAP file.
Neither cares where the messages come from: the recorder process (tools/log/record_node.py) feeds
them from a Zenoh subscription to every key of a run, ``formation simulate --record`` from the
reference simulator's tap, so both kinds of run give the same channels.

Channels:
- one per wire key (``formation/<run>/sense/3`` ...), JSON with a JSON Schema
  (agent/protocol/); log_time is the run's time origin (its wall-clock start in whole
  seconds, metadata ``time_origin_ns``) + the message's sim time, so Foxglove's clock reads the
  run's own date and time; publish_time is the wall-clock time it was received;
- ``/scene``: foxglove.SceneUpdate (protobuf, foxglove-sdk), every ``scene_period`` of sim
  time, and ``/tf``: foxglove.FrameTransform of the frame that follows the formation, at the
  same times (tools/log/scene.py);
- ``/diagnostics``: formation.Diagnostics (JSON, tools/log/diagnostics.py), every step;
- ``/delays``: formation.Delays (JSON), the real delays measured per channel, from every
  agent's reports (each second of a realtime run, and at its end) and the world's progress;
- ``/realtime``: formation.Realtime (JSON), a realtime run's progress each second as the world
  reports it: deadlines missed so far, agents without a recent command, the real delays;
- ``/plots``: formation.Plots (JSON), what the layout's plots draw: about 60 samples a run,
  each the extremes of its window of /diagnostics (tools/log/plots.py);
- ``/events``: foxglove.Log, each breach of the safety distance d as it begins and ends
  (tools/log/breaches.py), for Foxglove's Log panel;
- ``/rejected``: formation.Rejected (JSON), a payload that is not a message of the run
  (``Window.receive`` refused it: agent/protocol/window.py): its key, the reason, its size and
  its first ``REJECTED_BYTES`` bytes, for the first ``REJECTED_KEEP`` such payloads of a key
  and ``REJECTED_TOTAL`` in all (a flood of garbage cannot grow the log), at the sim time of
  the run's newest message; all of them are counted, by key and reason, in the log's
  ``formation-lab-rejected`` metadata. A rejected message is never written on the run's own
  channels, and the log's time span is the run's.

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

from agent import delays, protocol
from agent.errors import FormationError
from agent.protocol import CommandMsg, ProtocolError, Report, Status, Window, WorldState
from agent.protocol.window import Rejections
from tools.log import diagnostics, plots
from tools.log import scene as scene_mod
from tools.log import schema as log_schema
from tools.log.breaches import Breaches, Event
from tools.log.scene import SceneBuilder
from world.scenario import Scenario, formation_offsets, laplacian

SCENE_TOPIC = "/scene"
DIAGNOSTICS_TOPIC = "/diagnostics"
DELAYS_TOPIC = "/delays"
EVENTS_TOPIC = "/events"
PLOTS_TOPIC = "/plots"
REALTIME_TOPIC = "/realtime"
TF_TOPIC = "/tf"
REJECTED_TOPIC = "/rejected"
REJECTED_BYTES = 64  # of a rejected payload kept in the log
REJECTED_KEEP = 100  # rejected payloads kept per key
REJECTED_TOTAL = 1000  # rejected payloads kept in all
UNDECODED_PREFIX = "_undecoded/"  # where logs before /rejected kept the payloads they refused
META_NAME = "formation-lab"
REJECTED_META = "formation-lab-rejected"  # at the end: what was refused, by key and reason
CHUNK_SIM_SECONDS = 1.0


class LogExists(FormationError, FileExistsError):
    """A log is already at the path (nothing is overwritten unless asked)."""

    pass


def ns(t: float) -> int:
    return int(round(t * 1e9))


def wall_origin() -> int:
    """A time origin for a run starting now: the wall clock in whole seconds [ns]."""
    return int(time.time()) * 1_000_000_000


class Transcriber:
    """Turns wire messages into the log's channels and hands them to a sink.

    A sink has ``write(topic, schema, encoding, data, log_time_ns, publish_time_ns)`` (schema
    is a name from tools/log/schema.py, "foxglove.SceneUpdate" or None for raw bytes) and
    ``flush()``. The MCAP file is one sink; Foxglove's live WebSocket (``formation view``) is
    another.
    """

    def __init__(self, scenario: Scenario, sink, *, scene_period: float = 0.1,
                 time_origin_ns: int = 0) -> None:
        self.sc = scenario
        self.origin = time_origin_ns  # log_time = origin + sim time
        self.sink = sink
        self.counts: dict[str, int] = {}
        self.window = Window.of(scenario)  # what a message of the run may say
        self.rejected = Rejections()
        self.now = 0.0  # sim time of the newest message with one
        self.last_flush = 0.0
        self.scene = SceneBuilder(scenario, time_origin_ns)
        self.scene_every = max(1, int(round(scene_period / scenario.dt)))
        self.plot_every = plots.window_steps(scenario.steps)
        self.plot_window = plots.Window()
        self.lap, self.c = laplacian(scenario), formation_offsets(scenario)
        self.cmds: dict[int, dict[int, CommandMsg]] = {}  # step -> agent -> command
        self.pending: WorldState | None = None  # waits for the next one: its commands are in
        self.breaches = Breaches(scenario.ids, scenario.safety())
        self.last_cmds: dict[int, CommandMsg] = {}
        self.last_pairs: list[tuple[int, int]] = []
        self.scenes = 0

    def _write(self, topic: str, schema: str | None, encoding: str, data: bytes, t: float,
               recv_ns: int) -> None:
        self.sink.write(topic, schema, encoding, data, self.origin + ns(t), recv_ns)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def wire(self, key: str, payload: bytes,
             recv_ns: int | None = None) -> protocol.Message | None:
        """One message as it came off Zenoh on ``key``; the message, or None when it was not
        one of the run's."""
        recv_ns = time.time_ns() if recv_ns is None else recv_ns
        try:
            msg = self.window.receive(key, payload)
        except ProtocolError as exc:
            self._reject(key, payload, exc, recv_ns)
            return None
        t = sim_time(msg, self.sc.dt)
        if t is not None:
            self.now = max(self.now, t)
        self._write(key, msg.NAME, "json", msg.json_bytes(),
                    self.now if t is None else t, recv_ns)
        if isinstance(msg, CommandMsg):
            if self.pending is None or msg.step >= self.pending.step:  # else: too late to show
                self.cmds.setdefault(msg.step, {})[msg.agent] = msg
        elif isinstance(msg, Report | Status):
            self._delays(msg, recv_ns)
        elif isinstance(msg, WorldState):
            if self.pending is not None and msg.step > self.pending.step:
                self._derived(self.pending, recv_ns)
            self.pending = msg
        if self.now - self.last_flush >= CHUNK_SIM_SECONDS:
            self.sink.flush()
            self.last_flush = self.now
        return msg

    @property
    def undecoded(self) -> int:
        """How many payloads were refused (the name of the count in logs of old)."""
        return self.rejected.total

    def _reject(self, key: str, payload: bytes, exc: ProtocolError, recv_ns: int) -> None:
        """A payload that is not a message of the run: counted, and the first ones kept on
        ``/rejected``, never on the run's channels."""
        self.rejected.add(key, exc.reason)
        kept = self.counts.get(REJECTED_TOPIC, 0)
        of_key = self.rejected.by_key.get(key)
        if kept >= REJECTED_TOTAL or of_key is None or sum(of_key.values()) > REJECTED_KEEP:
            return
        self._write(REJECTED_TOPIC, "formation.Rejected", "json", protocol.dumps({
            "key": _clip(key), "reason": exc.reason, "error": _clip(str(exc)),
            "bytes": len(payload), "head": payload[:REJECTED_BYTES].hex()}),
            self.now, recv_ns)

    def finish(self) -> None:
        """Emit what waits for a next world state that will not come."""
        if self.pending is not None:
            recv_ns = time.time_ns()
            self._derived(self.pending, recv_ns, last=True)
            for ev in self.breaches.close(self.pending.t):
                self._event(ev, recv_ns)
            self.pending = None

    def _event(self, ev, recv_ns: int) -> None:
        self._write(EVENTS_TOPIC, "foxglove.Log", "protobuf",
                    ev.log(self.scene._stamp(ev.t)).encode(), ev.t, recv_ns)

    def _delays(self, msg: Report | Status, recv_ns: int) -> None:
        """``/delays``: per channel, the real delays a receiver has measured so far (an
        agent's reports, the world's progress), for plots of the delays as the run goes."""
        if isinstance(msg, Status) and msg.state == "running" and "missed_deadline" in msg.info:
            self._realtime(msg.info, recv_ns)
        if isinstance(msg, Report):
            source, agent, entries = f"agent {msg.agent}", msg.agent, msg.delays
        elif msg.state == "running" and msg.info.get("delays"):
            source, agent, entries = "world", -1, msg.info["delays"]
        else:
            return
        for channel, link in delays.by_channel(entries).items():
            stats = link.to_json()
            stats.pop("hist")
            self._write(DELAYS_TOPIC, "formation.Delays", "json", protocol.dumps(
                {"t": self.now, "source": source, "agent": agent, "channel": channel,
                 **stats}), self.now, recv_ns)

    def _realtime(self, info: dict, recv_ns: int) -> None:
        """``/realtime``: what makes a realtime run one, at the sim time the world reports."""
        worst = {"p99": 0.0, "max": 0.0}
        for link in delays.by_channel(info.get("delays", [])).values():
            stats = link.to_json()
            worst = {k: max(v, float(stats[k])) for k, v in worst.items()}
        t = float(info.get("t", self.now))
        # missed deadlines as a share of the agent-steps so far: a count grows to tens of
        # thousands and flattened the other series of its plot
        steps = max(int(info.get("step", round(t / self.sc.dt))), 1) * max(self.sc.n, 1)
        self._write(REALTIME_TOPIC, "formation.Realtime", "json", protocol.dumps({
            "t": t, "missed_deadline": int(info["missed_deadline"]),
            "missed_share": 100.0 * int(info["missed_deadline"]) / steps,
            "late_agents": int(info.get("late_agents", 0)), "rtf": float(info.get("rtf", 0.0)),
            "delay_p99": worst["p99"], "delay_max": worst["max"]}), t, recv_ns)

    def _derived(self, st: WorldState, recv_ns: int, last: bool = False) -> None:
        """Diagnostics (every step) and the scene (every few steps) for one world state."""
        cmds = self.cmds.pop(st.step, {})
        if last and not cmds and self.last_cmds:
            # the run's last state has no commands (nothing comes after it): what acted on
            # the agents is still the last commands' repulsion, not none
            cmds = self.last_cmds
        self.last_cmds = cmds
        diag, pairs = diagnostics.of_step(self.sc, self.lap, self.c, st, cmds)
        for old in [k for k in self.cmds if k < st.step]:  # commands that came too late
            del self.cmds[old]
        z = np.array([a.z for a in st.agents])
        self._write(DIAGNOSTICS_TOPIC, "formation.Diagnostics", "json",
                    protocol.dumps(diag), st.t, recv_ns)
        self.plot_window.add(diag)
        if st.step % self.plot_every == 0 or st.step >= self.sc.steps or last:
            sample = self.plot_window.take(st.t)
            if sample is not None:
                self._write(PLOTS_TOPIC, "formation.Plots", "json", protocol.dumps(sample),
                            st.t, recv_ns)
        if not self.scenes:  # the key to the scene, then what /events lists
            self._event(Event(st.t, "info", scene_mod.KEY), recv_ns)
            self._event(self.breaches.opening(st.t), recv_ns)
        for ev in self.breaches.step(st.t, z):
            self._event(ev, recv_ns)
        # the first state too, whatever its step (a recorder that joined late): a log opened
        # at its first instant shows the agents
        if st.step % self.scene_every == 0 or st.step >= self.sc.steps or not self.scenes or last:
            self.scenes += 1
            tf = self.scene.frame(st.t, z.tolist()).encode()  # first: the scene's frame
            self._write(TF_TOPIC, "foxglove.FrameTransform", "protobuf", tf, st.t, recv_ns)
            scene = self.scene.update(st.t, z.tolist(), pairs, self.breaches.take_recent(),
                                      self.breaches.places).encode()
            self._write(SCENE_TOPIC, "foxglove.SceneUpdate", "protobuf", scene, st.t, recv_ns)


def _clip(text: str, limit: int = 200) -> str:
    return text if len(text) <= limit else text[:limit - 3] + "..."


def sim_time(msg: protocol.Message, dt: float) -> float | None:
    """The sim time a message is about: its t, or its step times dt; None for a status."""
    if isinstance(msg, Status):
        return None
    t = getattr(msg, "t", None)
    if t is not None:
        return t
    step = getattr(msg, "step", None)
    return None if step is None else step * dt


def scene_schema():
    return scene_mod.protobuf_schema("foxglove.SceneUpdate")


# The channels the layout's plots, events and 3D panels read whole (Studio preloads them): in a
# swarm's log (more than scene.SWARM agents) each second's messages of these go in a chunk of
# their own after that second's chunk, so a viewer reads them without decompressing the scene
# (swarm_100's chunks hold 2.7 MB of scene a second: Studio's plots of it took minutes to fill,
# reading every chunk for /plots). A smaller run's chunks are read whole in a moment.
# /tf too: Studio's 3D panel preloads every transform of the log.
LIGHT_TOPICS = frozenset({PLOTS_TOPIC, REALTIME_TOPIC, EVENTS_TOPIC, TF_TOPIC})


class McapSink:
    """Channels into one MCAP file, with the run's metadata and the scenario attached."""

    def __init__(self, path: str | Path, scenario: Scenario, *, run: str, mode: str,
                 scenario_file: str | Path | None = None, overwrite: bool = False,
                 extra_meta: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.stream = open(self.path, "wb" if overwrite else "xb")  # noqa: SIM115
        except FileExistsError:
            raise LogExists(f"{self.path}: a log is already there") from None
        self.writer = Writer(self.stream, chunk_size=4 * 1024 * 1024,
                             compression=CompressionType.ZSTD)
        self.writer.start(profile="", library="formation-lab")
        self.schema_ids: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.sequence: dict[int, int] = {}
        self.light: list[dict[str, Any]] = []  # LIGHT_TOPICS messages since the last flush
        self.split_light = scenario.n > scene_mod.SWARM
        self.closed = False
        from importlib.metadata import PackageNotFoundError, version

        try:
            software = version("formation-lab")
        except PackageNotFoundError:
            software = "unknown"
        self.writer.add_metadata(META_NAME, {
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
        })
        if scenario_file is not None:
            try:
                data = Path(scenario_file).read_bytes()
            except OSError:
                data = None
            if data is not None:
                self.writer.add_attachment(create_time=time.time_ns(), log_time=0,
                                           name=Path(scenario_file).name,
                                           media_type="application/toml", data=data)

    def _schema(self, name: str) -> int:
        if name not in self.schema_ids:
            if scene_mod.is_protobuf(name):
                s = scene_mod.protobuf_schema(name)
                sid = self.writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
            else:
                sid = self.writer.register_schema(
                    name=name, encoding="jsonschema",
                    data=json.dumps(log_schema.SCHEMAS[name]).encode())
            self.schema_ids[name] = sid
        return self.schema_ids[name]

    def write(self, topic: str, schema: str | None, encoding: str, data: bytes, log_time: int,
              publish_time: int) -> None:
        key = f"{topic}\0{schema}"
        cid = self.channels.get(key)
        if cid is None:
            sid = self._schema(schema) if schema else 0
            cid = self.channels[key] = self.writer.register_channel(
                topic=topic, message_encoding=encoding, schema_id=sid)
        seq = self.sequence.get(cid, 0)
        self.sequence[cid] = seq + 1
        msg = {"channel_id": cid, "log_time": log_time, "data": data,
               "publish_time": publish_time, "sequence": seq}
        if self.split_light and topic in LIGHT_TOPICS:
            self.light.append(msg)
        else:
            self.writer.add_message(**msg)

    def _light_chunk(self) -> None:
        """Close the chunk in progress, then write the light channels' messages in their own."""
        if self.light:
            self.writer.flush()
            for msg in self.light:
                self.writer.add_message(**msg)
            self.light = []

    def flush(self) -> None:
        """Close the chunk in progress (and one of the light channels) and push it to disk."""
        self._light_chunk()
        self.writer.flush()
        try:
            os.fsync(self.stream.fileno())
        except OSError:
            pass

    def close(self) -> None:
        if not self.closed:
            self._light_chunk()
            self.writer.finish()
            self.stream.close()
            self.closed = True

    def size(self) -> int:
        try:
            return self.path.stat().st_size
        except OSError:
            return 0


class LogWriter(Transcriber):
    """A run's MCAP log: wire messages in, a finished Foxglove-ready file out."""

    def __init__(self, path: str | Path, scenario: Scenario, *, run: str, mode: str,
                 scenario_file: str | Path | None = None, overwrite: bool = False,
                 scene_period: float = 0.1, extra_meta: dict[str, str] | None = None,
                 time_origin_ns: int | None = None) -> None:
        origin = wall_origin() if time_origin_ns is None else int(time_origin_ns)
        self.mcap = McapSink(path, scenario, run=run, mode=mode, scenario_file=scenario_file,
                             overwrite=overwrite,
                             extra_meta={"time_origin_ns": str(origin), **(extra_meta or {})})
        super().__init__(scenario, self.mcap, scene_period=scene_period,
                         time_origin_ns=origin)
        self.path = self.mcap.path

    @property
    def closed(self) -> bool:
        return self.mcap.closed

    def close(self) -> dict[str, Any]:
        """Write what is pending, what was refused, the summary and the index; returns the
        counts."""
        if not self.closed:
            self.finish()
            self.mcap.writer.add_metadata(REJECTED_META, {
                "total": str(self.rejected.total),
                "by_key": json.dumps(self.rejected.per_key(100)),
                "by_reason": json.dumps(self.rejected.reasons(100))})
            self.mcap.close()
        return self.stats()

    def stats(self) -> dict[str, Any]:
        return {"path": str(self.path), "messages": sum(self.counts.values()),
                "undecoded": self.undecoded, "rejected": self.rejected.reasons(),
                "bytes": self.mcap.size()}


def default_log_path(scenario_name: str, directory: str | Path = "runs") -> Path:
    """``runs/<run id>-<time>.mcap``: the run id of the name (agent/protocol/keys.py), which
    is a file name whatever the name holds (a '/', a '*', thousands of characters)."""
    from agent.protocol import run_id_for

    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path(directory) / f"{run_id_for(scenario_name)}-{stamp}.mcap"
