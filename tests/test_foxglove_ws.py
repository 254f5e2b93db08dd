"""formation view takes Foxglove WebSocket clients of both subprotocol names (issue 12).

Real sessions: ``formation replay`` of a real log and ``formation view`` as processes, and plain
WebSocket clients (the ``websockets`` package) that offer only ``foxglove.websocket.v1`` (Studio
1.48, older Lichtblick) or only ``foxglove.sdk.v1`` (the current Foxglove app). Each must get
the subprotocol it offered, serverInfo, the advertised channels of the run, and, once
subscribed, data frames (opcode 1, u32 subscription id, u64 log time, payload). A client that
offers neither name is refused with HTTP 400, as foxglove-sdk's own server does. The front is
also tested alone, in front of an in-process foxglove-sdk server.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import struct
import time

import foxglove
import pytest
import websockets
from websockets.exceptions import InvalidStatus

from agent.zenoh_bus import free_port, loopback
from tools.live import foxglove_ws

from . import procs

pytestmark = pytest.mark.slow  # real processes and real Zenoh sessions

RUN = "paper_two_agents"
WANTED = {"/scene", "/tf", "/diagnostics", f"formation/{RUN}/state", f"formation/{RUN}/cmd/1"}


async def _connect(port: int, subprotocol: str, deadline: float, proc=None):
    while True:  # the server is up once the process has started it: retry until then
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"formation view exited: {proc.communicate()[1]}")
        try:
            return await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[subprotocol],
                                            open_timeout=5, max_size=None)
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.05)


async def _client(port: int, subprotocol: str, wanted: set[str], subscribe: str,
                  timeout: float, proc=None) -> dict:
    """Connect offering one subprotocol; read serverInfo and advertisements until ``wanted``
    are all there; subscribe to one topic and read three of its messages."""
    deadline = time.monotonic() + timeout
    ws = await _connect(port, subprotocol, deadline, proc)
    async with ws:
        chosen = ws.subprotocol
        info = json.loads(await asyncio.wait_for(ws.recv(), timeout))
        channels: dict[str, dict] = {}
        while not wanted <= set(channels):
            m = await asyncio.wait_for(ws.recv(), max(deadline - time.monotonic(), 0.01))
            if isinstance(m, str):
                d = json.loads(m)
                if d["op"] == "advertise":
                    channels.update({c["topic"]: c for c in d["channels"]})
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 3, "channelId": channels[subscribe]["id"]}]}))
        data = []
        while len(data) < 3:
            m = await asyncio.wait_for(ws.recv(), max(deadline - time.monotonic(), 0.01))
            if isinstance(m, bytes) and m[0] == 1:
                sub, log_time = struct.unpack_from("<IQ", m, 1)
                data.append((sub, log_time, m[13:]))
    return {"subprotocol": chosen, "info": info, "channels": channels, "data": data}


async def _both(port: int, wanted: set[str], subscribe: str, timeout: float, proc=None):
    return await asyncio.gather(
        _client(port, foxglove_ws.V1, wanted, subscribe, timeout, proc),
        _client(port, foxglove_ws.SDK, wanted, subscribe, timeout, proc))


async def _refused(port: int, subprotocols: list[str] | None) -> int:
    try:
        ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=subprotocols,
                                      open_timeout=5)
    except InvalidStatus as exc:
        return exc.response.status_code
    await ws.close()
    return 101


def test_view_serves_clients_of_both_subprotocols(sim_log):
    endpoint = loopback(free_port())
    port = free_port()
    rep = procs.start("replay", sim_log, "--speed", "5", "--loop", "--listen", endpoint,
                      "--wait-subscriber")
    view = procs.start("view", "--port", port, "--connect", endpoint)
    try:
        old, new = asyncio.run(_both(port, WANTED, "/diagnostics", 120, view))
        refused = asyncio.run(_refused(port, ["some.other.v1"]))
        os.kill(view.pid, signal.SIGINT)
        _, err = view.communicate(timeout=30)
    finally:
        procs.stop(view)
        procs.stop(rep)
    assert old["subprotocol"] == foxglove_ws.V1 and new["subprotocol"] == foxglove_ws.SDK
    for got in (old, new):
        assert got["info"]["op"] == "serverInfo" and got["info"]["name"] == "formation-lab"
        assert got["channels"]["/scene"]["schemaName"] == "foxglove.SceneUpdate"
        assert got["channels"]["/tf"]["schemaName"] == "foxglove.FrameTransform"
        assert [sub for sub, _, _ in got["data"]] == [3, 3, 3]
        assert all(json.loads(p)["t"] >= 0 for _, _, p in got["data"])
    assert refused == 400
    assert view.returncode == 0, err
    assert f"ws://127.0.0.1:{port}" in err and "Traceback" not in err, err


def test_the_front_alone_relays_both_ways_and_both_names():
    """An in-process foxglove-sdk server with one channel, the front before it."""
    ctx = foxglove.Context()
    server = foxglove.start_server(host="127.0.0.1", port=0, context=ctx)
    front = foxglove_ws.Front(server.port).start()
    channel = foxglove.Channel("/probe", schema=foxglove.Schema(
        name="probe", encoding="jsonschema",
        data=json.dumps({"type": "object", "properties": {"n": {"type": "integer"}}}).encode()),
        message_encoding="json", context=ctx)
    stop = False

    async def feed():
        n = 0
        while not stop:
            channel.log(json.dumps({"n": n}).encode(), log_time=n)
            n += 1
            await asyncio.sleep(0.02)

    async def run():
        nonlocal stop
        task = asyncio.create_task(feed())
        try:
            return await _both(front.port, {"/probe"}, "/probe", 30)
        finally:
            stop = True
            await task

    try:
        old, new = asyncio.run(run())
        assert asyncio.run(_refused(front.port, None)) == 400  # no subprotocol at all
        assert asyncio.run(_refused(front.port, [foxglove_ws.V1, foxglove_ws.SDK])) == 101
    finally:
        front.stop()
        server.stop()
    for got in (old, new):
        ns = [json.loads(p)["n"] for _, _, p in got["data"]]
        assert ns == sorted(ns) and [t for _, t, _ in got["data"]] == ns
    assert front.clients >= 3


def test_a_taken_port_is_one_line():
    server = foxglove.start_server(host="127.0.0.1", port=0, context=foxglove.Context())
    try:
        with pytest.raises(foxglove_ws.FrontError, match=f"127.0.0.1:{server.port}"):
            foxglove_ws.Front(server.port, server.port).start()
    finally:
        server.stop()
