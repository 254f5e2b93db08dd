"""``formation view``: a run, live, in Foxglove, through Foxglove's own WebSocket server.

A Zenoh client subscribes to ``formation/**`` (or one run's keys); every message goes through
the same ``tools.log.recorder.Transcriber`` as the MCAP recorder, with a sink that logs to
foxglove-sdk channels instead of a file. So Foxglove shows the very channels of a log: one per
wire key (JSON, with the JSON Schemas of tools/log/schema.py), ``/diagnostics`` (JSON) and
``/scene`` (foxglove.SceneUpdate: the protobuf bytes the Transcriber makes, logged on a channel
that carries Foxglove's published protobuf schema, ``SceneUpdate.get_schema()``) and ``/tf``.
Log time is the run's time origin (from its params: the world's start, or the replayed log's)
+ sim time, as in a log, and the server broadcasts it as its clock (capability Time); every
later run the viewer follows keeps the first one's origin, so each starts at the same instant,
sim time 0, and the front (tools/live/foxglove_ws.py) gives each client that clock first.

The Transcriber needs the run's scenario: the viewer asks the run's params queryable, which the
world answers in a live run and ``formation replay`` answers for a replayed one.

Which run: the one given with ``--run``, else the first one heard; when that one has ended
(status done or error) or has been silent for a while, a message of another run switches to it.
When sim time jumps back (``formation replay --loop`` starting over), the view starts afresh
and tells the connected clients to reset (a new session id). Payloads that are not messages of
the run (agent/protocol/window.py) are counted and shown on ``/rejected`` only, as in a log.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable

import foxglove
import zenoh
from foxglove.websocket import Capability

from agent.bus import Bus, BusError
from agent.discovery import fetch_params
from agent.errors import FormationError
from agent.protocol import ROOT, Keys, ProtocolError, Status
from agent.zenoh_bus import ZenohBus
from tools.log import scene as scene_mod
from tools.log import schema as log_schema
from tools.log.recorder import Transcriber, sim_time, wall_origin
from world import scenario as scenario_mod

SILENT_SWITCH = 5.0  # [s] a run silent this long may be replaced by another
RETRY_PARAMS = 5.0  # [s] between two params queries for a run that did not answer
BACKWARDS = 1.0  # [s] of sim time: a message this far behind means the run started over


class ViewError(FormationError, RuntimeError):
    """The viewer cannot start (its port is taken); str() is one line."""


class FoxgloveSink:
    """A Transcriber sink: one foxglove channel per topic, logged with the Transcriber's
    log_time (time origin + sim time)."""

    def __init__(self, context: foxglove.Context) -> None:
        self.ctx = context
        self.channels: dict[str, foxglove.Channel] = {}
        self.skipped = 0

    def _channel(self, topic: str, schema: str) -> foxglove.Channel:
        ch = self.channels.get(topic)
        if ch is None:
            if scene_mod.is_protobuf(schema):
                ch = foxglove.Channel(topic, schema=scene_mod.protobuf_schema(schema),
                                      message_encoding="protobuf", context=self.ctx)
            else:
                ch = foxglove.Channel(topic, schema=foxglove.Schema(
                    name=schema, encoding="jsonschema",
                    data=json.dumps(log_schema.SCHEMAS[schema]).encode()),
                    message_encoding="json", context=self.ctx)
            self.channels[topic] = ch
        return ch

    def write(self, topic: str, schema: str | None, encoding: str, data: bytes, log_time: int,
              publish_time: int) -> None:
        if schema is None:  # raw bytes of a payload that did not decode: nothing to show
            self.skipped += 1
            return
        self._channel(topic, schema).log(data, log_time=log_time)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        for ch in self.channels.values():
            ch.close()
        self.channels.clear()


def run_of(key: str) -> str | None:
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        return None
    return parts[1]


class Viewer:
    """Zenoh messages in, Foxglove channels out."""

    def __init__(self, bus: Bus, server, context: foxglove.Context, *,
                 run: str | None = None, wait: float = 10.0,
                 log: Callable[[str], None] | None = None, front=None) -> None:
        self.bus, self.server, self.ctx = bus, server, context
        self.front = front  # tools/live/foxglove_ws.Front: sets each client's clock
        self.fixed = run
        self.wait = wait
        self.log = log or (lambda text: print(f"view: {text}", file=sys.stderr, flush=True))
        self.run: str | None = None
        self.mode = ""
        self.origin = 0
        self.clock_origin: int | None = None
        self.sc = None
        self.sink: FoxgloveSink | None = None
        self.tr: Transcriber | None = None
        self.ended = False
        self.last_heard = 0.0
        self.failed: dict[str, float] = {}
        self.ignored: set[str] = set()
        self.last_time_sent = -1
        self.last_time_wall = 0.0
        self.messages = 0

    def declare(self) -> str:
        key = Keys(self.fixed).everything if self.fixed else f"{ROOT}/**"
        self.channel = self.bus.channel(key)
        return key

    def close(self) -> None:
        if self.sink is not None:
            self.sink.close()

    def poll(self, timeout: float = 0.5) -> None:
        got = self.bus.recv(self.channel, timeout)
        while got is not None:
            self.handle(*got, time.time_ns())
            got = self.bus.try_recv(self.channel)

    # --- runs -----------------------------------------------------------------------------

    def _follow(self, run: str) -> bool:
        """Start following ``run``: fetch its scenario; False if it does not answer."""
        tried = self.failed.get(run)
        if tried is not None and time.monotonic() - tried < RETRY_PARAMS:
            return False
        try:
            params = fetch_params(self.bus, Keys(run), self.wait)
            sc = scenario_mod.from_dict(params.scenario, where=f"scenario of run '{run}'")
            info = params.run
        except FormationError as exc:  # NoWorld, ScenarioError: one line, then retry later
            self.failed[run] = time.monotonic()
            self.log(f"run '{run}': {exc}; its messages are ignored for now")
            return False
        self.failed.pop(run, None)
        if self.tr is not None:
            self.tr.finish()  # the previous run's last state, while its channels are open
            self.tr = None
        if self.sink is not None:
            self.sink.close()  # unadvertise the previous run's channels
        self.run, self.sc, self.mode = run, sc, str(info.get("mode", "?"))
        # the run's clock: the world's (or the replayed log's) origin, else now; a later run
        # keeps the first one's, so that each run's sim time 0 is the same instant: Studio 1.48
        # never moves a live source's start time later (it keeps the earliest clock it saw,
        # even across a new session), so a second run with a clock of its own read as a late
        # part of the first one's timeline; with one origin, it starts over at sim time 0
        if self.clock_origin is None:
            self.clock_origin = int(info.get("time_origin_ns") or wall_origin())
        self.origin = self.clock_origin
        self.sink = FoxgloveSink(self.ctx)
        self._fresh()
        source = "a replay" if info.get("replay") else f"mode {self.mode}"
        # (on stderr only: Studio 1.48 lists a server's status message, even of level info,
        # as a "Player problem", and the Problems tab of a healthy run read "1")
        self.log(f"following run '{run}' ({sc.n} agents, {source})")
        return True

    def _fresh(self) -> None:
        """A new Transcriber (the run started, or started over): clients reset their state."""
        if self.tr is not None:
            self.tr.finish()
        self.tr = Transcriber(self.sc, self.sink, time_origin_ns=self.origin)
        self.ended = False
        self.last_time_sent, self.last_time_wall = -1, 0.0  # the new clock at the first message
        if self.front is not None:  # before the reset: clients then start at sim time 0
            self.front.start_ns = self.origin
        self.server.clear_session()

    def handle(self, key: str, payload: bytes, recv_ns: int) -> None:
        run = run_of(key)
        if run is None:
            return
        now = time.monotonic()
        if run != self.run:
            switch = self.run is None or (self.fixed is None and (
                self.ended or now - self.last_heard > SILENT_SWITCH))
            if not switch:
                if run not in self.ignored:
                    self.ignored.add(run)
                    self.log(f"run '{run}' ignored while following '{self.run}'")
                return
            if not self._follow(run):
                return
        self.last_heard = now
        assert self.tr is not None and self.sc is not None
        try:  # the Transcriber checks it again, with the window of the run it then follows
            msg = self.tr.window.receive(key, payload)
        except ProtocolError:
            msg = None
        if msg is not None:
            t = sim_time(msg, self.sc.dt)
            if t is not None and t < self.tr.now - BACKWARDS:
                self.log(f"run '{run}' started over")
                # a new launch under the same run id has a clock of its own: ask again (a
                # replay that loops answers with the same one)
                if not self._follow(run):
                    self._fresh()
            if isinstance(msg, Status) and msg.state in ("done", "error"):
                self.ended = True
        self.tr.wire(key, payload, recv_ns)
        self.messages += 1
        stamp = self.origin + int(round(self.tr.now * 1e9))
        if stamp > self.last_time_sent and (self.ended or now - self.last_time_wall >= 0.05):
            self.last_time_sent, self.last_time_wall = stamp, now
            self.server.broadcast_time(stamp)
        if self.ended:
            self.tr.finish()  # the last state's diagnostics and scene: no next state comes


def start_server(port: int, context: foxglove.Context):
    """Foxglove's WebSocket server on 127.0.0.1 only."""
    try:
        return foxglove.start_server(name="formation-lab", host="127.0.0.1", port=port,
                                     capabilities=[Capability.Time], context=context)
    except RuntimeError as exc:
        raise ViewError(f"--port {port}: cannot serve on 127.0.0.1: "
                        f"{str(exc).removeprefix('FoxgloveError: ')}") from None


def _connect(conf: zenoh.Config, where: str) -> ZenohBus:
    """A bus; a client waits (until interrupted) for its router or peer to be up."""
    said = False
    while True:
        try:
            return ZenohBus.open(conf)
        except BusError:
            if not said:
                target = where or "the configured endpoints"
                print(f"view: waiting for a Zenoh peer or router at {target} (a world, "
                      "formation replay, ...)", file=sys.stderr, flush=True)
                said = True
            time.sleep(0.2)


def run_view(conf: zenoh.Config, *, port: int, run: str | None = None, where: str = "",
             wait: float = 10.0) -> None:
    """Serve until interrupted (KeyboardInterrupt propagates, after everything is closed)."""
    from tools.live.foxglove_ws import Front, FrontError

    context = foxglove.Context()
    server = start_server(0, context)  # private; clients come through the front
    try:  # the front accepts foxglove.websocket.v1 clients too (tools/live/foxglove_ws.py)
        front = Front(server.port, port).start()
    except FrontError as exc:
        server.stop()
        raise ViewError(f"--port {port}: {exc}") from exc
    bus = None
    viewer = None
    try:
        print(f"view: Foxglove WebSocket server on ws://127.0.0.1:{front.port} (subprotocol "
              "foxglove.websocket.v1 or foxglove.sdk.v1)", file=sys.stderr, flush=True)
        bus = _connect(conf, where)
        viewer = Viewer(bus, server, context, run=run, wait=wait, front=front)
        key = viewer.declare()
        print(f"view: subscribed to {key}" + (f" via {where}" if where else ""),
              file=sys.stderr, flush=True)
        while True:
            viewer.poll(0.5)
    finally:
        if viewer is not None:
            viewer.close()
        if bus is not None:
            bus.close()
        front.stop()
        server.stop()
