"""formation view (issue 4): a run on Foxglove's WebSocket protocol, from a replay.

A plain WebSocket client (the ``websockets`` package) speaks Foxglove's protocol to the
viewer: foxglove-sdk 0.30's server accepts the subprotocol "foxglove.sdk.v1" (it rejects
"foxglove.websocket.v1" with HTTP 400), sends "serverInfo", then "advertise" for its channels,
and after a "subscribe" binary message data frames (opcode 1, u32 subscription id, u64 log
time in ns, payload).
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import struct
import time

import pytest
import websockets

from agent.zenoh_bus import free_port, loopback
from tools.log import reader as logread
from tools.log.schema import SCHEMAS

from . import procs

pytestmark = pytest.mark.slow  # real processes and real Zenoh sessions

SUBPROTOCOL = "foxglove.sdk.v1"
RUN = "paper_two_agents"


async def _session(port: int, proc, timeout: float) -> dict:
    """Connect, read serverInfo and the advertised channels until the run's are all there,
    subscribe to /diagnostics and read a few of its messages."""
    deadline = time.monotonic() + timeout
    while True:  # the server is up once the process has started it: retry until then
        if proc.poll() is not None:
            raise AssertionError(f"formation view exited: {proc.communicate()[1]}")
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                                          open_timeout=5)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.05)
    wanted = {"/scene", "/diagnostics", f"formation/{RUN}/state",
              *(f"formation/{RUN}/{kind}/{a}" for kind in ("sense", "beacon", "cmd")
                for a in (1, 2))}
    async with ws:
        assert ws.subprotocol == SUBPROTOCOL
        first = json.loads(await asyncio.wait_for(ws.recv(), timeout))
        channels: dict[str, dict] = {}
        while not wanted <= set(channels):
            left = deadline - time.monotonic()
            assert left > 0, f"advertised only {sorted(channels)}"
            m = await asyncio.wait_for(ws.recv(), left)
            if isinstance(m, str):
                d = json.loads(m)
                if d["op"] == "advertise":
                    channels.update({c["topic"]: c for c in d["channels"]})
                elif d["op"] == "unadvertise":
                    gone = set(d["channelIds"])
                    channels = {t: c for t, c in channels.items() if c["id"] not in gone}
        diag = channels["/diagnostics"]["id"]
        await ws.send(json.dumps({"op": "subscribe",
                                  "subscriptions": [{"id": 7, "channelId": diag}]}))
        data = []
        while len(data) < 5:
            left = deadline - time.monotonic()
            assert left > 0, "no /diagnostics message came"
            m = await asyncio.wait_for(ws.recv(), left)
            if isinstance(m, bytes) and m[0] == 1:
                sub_id, log_time = struct.unpack_from("<IQ", m, 1)
                data.append((sub_id, log_time, json.loads(m[13:])))
    return {"serverInfo": first, "channels": channels, "diagnostics": data}


def test_view_of_a_replay_advertises_the_run(sim_log):
    endpoint = loopback(free_port())
    port = free_port()
    rep = procs.start("replay", sim_log, "--speed", "5", "--loop", "--listen", endpoint,
                      "--wait-subscriber")
    view = procs.start("view", "--port", port, "--connect", endpoint)
    try:
        got = asyncio.run(_session(port, view, timeout=120))
        os.kill(view.pid, signal.SIGINT)
        _, view_err = view.communicate(timeout=30)
    finally:
        procs.stop(view)
        procs.stop(rep)
    info = got["serverInfo"]
    assert info["op"] == "serverInfo" and info["name"] == "formation-lab"
    assert "time" in info["capabilities"]
    ch = got["channels"]
    assert ch["/scene"]["encoding"] == "protobuf"
    assert ch["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert ch["/scene"]["schemaEncoding"] == "protobuf"
    assert ch["/diagnostics"]["encoding"] == "json"
    assert ch["/diagnostics"]["schemaEncoding"] == "jsonschema"
    assert json.loads(ch["/diagnostics"]["schema"]) == SCHEMAS["formation.Diagnostics"]
    cmd = ch[f"formation/{RUN}/cmd/1"]
    assert cmd["schemaName"] == "formation.Command"
    assert json.loads(cmd["schema"]) == SCHEMAS["formation.Command"]
    origin = logread.time_origin_ns(logread.open_log(sim_log).meta)
    assert origin > 1_600_000_000 * 10**9
    for sub_id, log_time, d in got["diagnostics"]:
        assert sub_id == 7
        assert log_time == origin + round(d["t"] * 1e9)  # the replayed log's clock
        assert d["min_distance"] > 0 and d["step"] == round(d["t"] / 0.01)
    # Ctrl-C is how a viewer ends: exit 0, no traceback, the replay's params were used
    assert view.returncode == 0, view_err
    assert "Traceback" not in view_err
    assert f"following run '{RUN}' (2 agents, a replay)" in view_err


def test_bad_port_and_run_are_one_line(formation):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        taken = s.getsockname()[1]
        ep = loopback(free_port())
        for args, text in ((["--port", str(taken)], f"--port {taken}"),
                           (["--port", "70000"], "--port"),
                           (["--run", "a/b"], "--run")):
            r = formation("view", *args, "--connect", ep, timeout=60)
            assert r.returncode == 2, (args, r.stderr)
            assert len(r.stderr.strip().splitlines()) == 1, r.stderr
            assert text in r.stderr and "Traceback" not in r.stderr


def test_a_viewer_with_credentials_says_which_endpoint_it_waits_for(formation, tmp_path):
    """Issue 25: with --credentials it said "waiting for ... at the endpoints in
    .../viewer.json5", a file where it meant an endpoint."""
    ep = loopback(free_port())  # nothing listens there
    r = formation("credentials", "configs/paper_two_agents.toml", "--out", tmp_path / "cr",
                  "--run", "demo", "--endpoint", ep)
    assert r.returncode == 0, r.stderr
    proc = procs.start("view", "--run", "demo", "--credentials", tmp_path / "cr", "--port", "0")
    try:
        line = ""
        while "waiting for" not in line:
            line = proc.stderr.readline()
            assert line, "the viewer ended without saying what it waits for"
        assert f"waiting for a Zenoh peer or router at {ep} " in line and "json5" not in line
        os.kill(proc.pid, signal.SIGINT)
        proc.communicate(timeout=30)
    finally:
        procs.stop(proc)


class FakeServer:
    def __init__(self) -> None:
        self.sessions = 0
        self.times: list[int] = []
        self.statuses: list[tuple] = []

    def clear_session(self) -> None:
        self.sessions += 1

    def broadcast_time(self, ns: int) -> None:
        self.times.append(ns)

    def publish_status(self, *args, **kw) -> None:
        self.statuses.append(args)


def test_viewer_follows_restarts_and_switches_runs(sim_log, monkeypatch):
    """The Viewer alone, fed a log's messages: one run at a time, a fresh start when sim time
    jumps back, the next run once the first is done."""
    import foxglove

    from agent.protocol import Params, Status
    from tools.live import view
    from tools.log import reader as logread

    log = logread.open_log(sim_log)
    scenario = json.loads(log.meta["scenario"])
    origin = 1_700_000_000 * 10**9  # the run's clock, as its params give it
    asked = []

    def fake_fetch(bus, keys, wait):
        asked.append(keys.run)
        # the second answer: the run started over with a clock of its own (a new launch)
        start = origin if len(asked) == 1 else origin + 600 * 10**9
        return Params(log.scenario.run_spec(), scenario,
                      {"mode": "simulate", "replay": True, "time_origin_ns": start})

    monkeypatch.setattr(view, "fetch_params", fake_fetch)
    server = FakeServer()
    lines: list[str] = []
    v = view.Viewer(None, server, foxglove.Context(), log=lines.append)
    wire = [(k, p) for k, p, _ in logread.wire_messages(sim_log)]
    for k, p in wire:
        v.handle(k, p, 0)
    assert asked == [RUN] and server.sessions == 1
    topics = set(v.sink.channels)
    assert {"/scene", "/diagnostics", f"formation/{RUN}/cmd/1"} <= topics
    assert v.tr.counts["/diagnostics"] == 300  # the last state waits for a next one
    assert server.times == sorted(server.times)
    assert origin <= server.times[0] and server.times[-1] <= origin + round(3.0 * 1e9)

    before = len(server.times)
    for k, p in wire[:50]:  # --loop: the log again from the start
        v.handle(k, p, 0)
    assert f"run '{RUN}' started over" in lines and server.sessions == 2
    assert asked == [RUN, RUN]  # and its clock asked again, but the view's clock stays the
    # first run's: the new run starts over at its sim time 0 (Studio 1.48 never moves a live
    # start time later: on the new run's own clock it read as a late part of the old run)
    again = server.times[before:]
    assert again and again[0] == origin and all(t < origin + 600 * 10**9 for t in again)

    other = [(k.replace(RUN, "other"), p) for k, p in wire[:50]]
    v.handle(*other[0], 0)  # RUN is neither done nor silent: ignored
    assert v.run == RUN and f"run 'other' ignored while following '{RUN}'" in lines
    v.handle(f"formation/{RUN}/status", Status("done", 300, {}).encode(), 0)
    for k, p in other:
        v.handle(k, p, 0)
    assert v.run == "other" and asked == [RUN, RUN, "other"] and server.sessions == 3
    assert "formation/other/cmd/1" in v.sink.channels
    # no status messages: Studio 1.48 shows any, even an info, as a problem of the connection
    assert server.statuses == []
    assert not any(t.startswith(f"formation/{RUN}/") for t in v.sink.channels)
    v.close()


class _Client:
    """A foxglove.websocket.v1 client in a thread of its own (as Studio 1.48 connects): every
    serverInfo, advertise and time message it gets, in order."""

    def __init__(self, port: int) -> None:
        import threading

        self.port = port
        self.frames: list[tuple[str, int]] = []
        self.ready = threading.Event()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self.thread.start()
        assert self.ready.wait(30), "the client did not connect"

    async def _run(self) -> None:
        async with websockets.connect(f"ws://127.0.0.1:{self.port}",
                                      subprotocols=["foxglove.websocket.v1"]) as ws:
            self.ready.set()
            while not self.stop.is_set():
                try:
                    m = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                if isinstance(m, str):
                    op = json.loads(m)["op"]
                    if op in ("serverInfo", "advertise"):
                        self.frames.append((op, 0))
                elif m[0] == 2:
                    self.frames.append(("time", struct.unpack_from("<Q", m, 1)[0]))

    def wait_for(self, what, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while not what(self.frames):
            assert time.monotonic() < deadline, self.frames[-10:]
            time.sleep(0.02)

    def close(self) -> list[tuple[str, int]]:
        self.stop.set()
        self.thread.join(10)
        return self.frames


def _first_times(frames) -> list[int]:
    """The first clock each session (after each serverInfo) of a client read."""
    out, waiting = [], False
    for kind, value in frames:
        if kind == "serverInfo":
            waiting = True
        elif kind == "time" and waiting:
            out.append(value)
            waiting = False
    return out


def test_every_clients_clock_starts_at_the_runs_sim_time_zero(sim_log, monkeypatch):
    """Issue 25: Studio 1.48 starts a live timeline at the first clock it reads once channels
    are advertised (1970 before any): a client that connects before a run, one that sees a
    second run of the same id begin, and one that connects mid-run all read the run's sim time
    0 first, then the run's clock (the real sdk server behind the real front, fed a log). The
    second run, whose world has a clock of its own, starts at the same instant as the first:
    Studio never moves a live start time later, so its timeline starts over at sim time 0."""
    import foxglove

    from agent.protocol import Params
    from tools.live import view
    from tools.live.foxglove_ws import Front

    log = logread.open_log(sim_log)
    scenario = json.loads(log.meta["scenario"])
    o1, o2 = 1_700_000_000 * 10**9, 1_700_000_600 * 10**9
    asked = []

    def fake_fetch(bus, keys, wait):
        asked.append(keys.run)
        start = o1 if len(asked) == 1 else o2  # the second launch: a clock of its own
        return Params(log.scenario.run_spec(), scenario,
                      {"mode": "lockstep", "time_origin_ns": start})

    monkeypatch.setattr(view, "fetch_params", fake_fetch)
    context = foxglove.Context()
    server = view.start_server(0, context)
    front = Front(server.port, 0).start()
    clients = []
    try:
        v = view.Viewer(None, server, context, log=lambda _: None, front=front)
        wire = [(k, p) for k, p, _ in logread.wire_messages(sim_log)]
        before = _Client(front.port)  # before any run
        clients.append(before)
        before.wait_for(lambda f: f and f[0][0] == "serverInfo")
        half = len(wire) // 2
        for k, p in wire[:half]:
            v.handle(k, p, 0)
        before.wait_for(lambda f: any(kind == "time" and t > o1 for kind, t in f))
        mid = _Client(front.port)  # mid-run: the server's clock is well past sim time 0
        clients.append(mid)
        mid.wait_for(lambda f: any(kind == "time" for kind, _ in f))
        for k, p in wire[half:]:
            v.handle(k, p, 0)
        for k, p in wire[:half]:  # a second run of the same id, with a clock of its own
            v.handle(k, p, 0)
        assert asked == [RUN, RUN]
        for c in (before, mid):  # the second session's clock
            c.wait_for(lambda f: len(_first_times(f)) == 2)
        after = _Client(front.port)
        clients.append(after)
        after.wait_for(lambda f: any(kind == "time" for kind, _ in f))
        v.close()
    finally:
        got = [c.close() for c in clients]
        front.stop()
        server.stop()
    before_f, mid_f, after_f = got
    assert _first_times(before_f) == [o1, o1]  # each run's sim time 0, never 1970
    assert _first_times(mid_f) == [o1, o1]  # not the moment it connected
    assert _first_times(after_f) == [o1]
    for frames in got:
        times = [t for kind, t in frames if kind == "time"]
        # the runs' sim time (3 s long), on the first run's clock; never 0, never the second's
        assert times and all(o1 <= t <= o1 + 3 * 10**9 for t in times)
        assert not any(t >= o2 for t in times)


def test_the_viewer_keeps_garbage_apart_and_its_clock_the_runs(sim_log, monkeypatch):
    """Issue 24: every garbage of tests/garbage.py on the run's keys, between the log's
    messages: the viewer neither ends nor shows it on the run's channels (only on
    /rejected, counted by key and reason), and its clock stays within the run."""
    import foxglove

    from agent.protocol import Keys, Params
    from tools.live import view
    from tools.log import reader as logread

    from .test_insider import _every

    log = logread.open_log(sim_log)
    scenario = json.loads(log.meta["scenario"])
    origin = 1_700_000_000 * 10**9
    monkeypatch.setattr(view, "fetch_params", lambda bus, keys, wait: Params(
        log.scenario.run_spec(), scenario, {"mode": "simulate", "time_origin_ns": origin}))
    server = FakeServer()
    v = view.Viewer(None, server, foxglove.Context(), log=lambda line: None)
    wire = [(k, p) for k, p, _ in logread.wire_messages(sim_log)]
    garbage = [(k, p) for k, _, p in _every(Keys(RUN), steps=log.scenario.steps)]
    v.handle(*wire[0], 0)
    for i, (k, p) in enumerate(wire[1:]):
        v.handle(k, p, 0)
        if i < len(garbage):
            v.handle(*garbage[i], 0)
    assert v.tr.rejected.total == len(garbage)
    assert v.tr.counts["/rejected"] == len(garbage)
    assert v.tr.counts[f"formation/{RUN}/state"] == log.scenario.steps + 1
    assert server.times == sorted(server.times)
    assert server.times[-1] <= origin + round(3.0 * 1e9)
    v.close()
