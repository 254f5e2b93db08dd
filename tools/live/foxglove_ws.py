"""A loopback WebSocket front for foxglove-sdk's server that speaks both subprotocol names.

Foxglove's WebSocket protocol goes by two subprotocol names: ``foxglove.websocket.v1``
(Foxglove Studio up to its open-source 1.48, Lichtblick releases before December 2025) and
``foxglove.sdk.v1`` (the current Foxglove app); Foxglove states they are the same protocol.
foxglove-sdk 0.30's server accepts only the second and has no option for the name, so an older
client gets HTTP 400. This front listens where the user asked (127.0.0.1 only), accepts a
client offering either name (``foxglove.sdk.v1`` preferred when both are offered; neither:
HTTP 400, as the sdk does), opens one connection per client to the sdk server on its private
loopback port with ``foxglove.sdk.v1``, and relays every frame both ways unchanged, text as
text and binary as binary, until either side closes. The protocol's messages do not carry the
subprotocol name, so nothing else needs translating.

The clock: Foxglove Studio 1.48 takes a live source's start as the earliest clock it has seen
once channels are advertised, and reads 0 (1970) before a first "time" message; so a client
that connected mid-run started at its connection, and one that saw the session reset for a new
run (a new "serverInfo") started at 1970. After each "serverInfo" it relays, the front sends
that client the run's sim time 0 (``start_ns``, set by the viewer) as a "time" message, and
holds back the server's own "time" messages until the channels are advertised: whenever a
client connects, its timeline starts at the run's sim time 0 and then follows the run.

It runs its own asyncio loop in a daemon thread (the viewer's main loop is synchronous).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import struct
import threading

from websockets.asyncio.client import connect
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed

V1 = "foxglove.websocket.v1"
SDK = "foxglove.sdk.v1"
SUBPROTOCOLS = (SDK, V1)  # in order of preference
HOST = "127.0.0.1"
CLOSE_TIMEOUT = 1.0  # [s] for a close handshake; both ends are on this machine
TIME_OPCODE = 0x02  # Foxglove WebSocket protocol: server "time" (opcode, u64 ns little-endian)


def time_frame(ns: int) -> bytes:
    return struct.pack("<BQ", TIME_OPCODE, ns)


def _op(frame: str) -> str | None:
    try:
        return json.loads(frame).get("op")
    except (ValueError, AttributeError):
        return None


class FrontError(RuntimeError):
    """The front cannot listen (its port is taken); str() is one line."""


class Front:
    """Listen on 127.0.0.1:``port`` (0: a free one) and relay to 127.0.0.1:``upstream``."""

    def __init__(self, upstream: int, port: int = 0) -> None:
        self.upstream = upstream
        self.requested = port
        self.port = 0
        self.clients = 0  # connections relayed so far
        self.start_ns: int | None = None  # the followed run's sim time 0 [ns], for its clock
        self._loop = asyncio.new_event_loop()
        self._server: Server | None = None
        self._thread = threading.Thread(target=self._loop.run_forever, name="foxglove-ws-front",
                                        daemon=True)

    def start(self) -> Front:
        self._thread.start()
        future = asyncio.run_coroutine_threadsafe(self._listen(), self._loop)
        try:
            future.result(timeout=10)
        except OSError as exc:
            self.stop()
            raise FrontError(f"cannot serve on {HOST}:{self.requested}: "
                             f"{exc.strerror or exc}") from None
        return self

    async def _listen(self) -> None:
        # no compression: the sdk server offers none either, and frames are relayed as they are
        self._server = await serve(self._relay, HOST, self.requested,
                                   subprotocols=list(SUBPROTOCOLS), compression=None,
                                   max_size=None, ping_interval=None,
                                   close_timeout=CLOSE_TIMEOUT)
        self.port = self._server.sockets[0].getsockname()[1]

    async def _relay(self, client: ServerConnection) -> None:
        self.clients += 1
        try:
            async with connect(f"ws://{HOST}:{self.upstream}", subprotocols=[SDK],
                               compression=None, max_size=None, ping_interval=None,
                               open_timeout=10, close_timeout=CLOSE_TIMEOUT) as upstream:
                pumps = [asyncio.create_task(_pump(client, upstream)),
                         asyncio.create_task(self._pump_down(upstream, client))]
                _, pending = await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
                for task in pending:
                    task.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await task
        except (OSError, ConnectionClosed, TimeoutError):
            pass  # the sdk server went away, or the client did: its connection just ends

    async def _pump_down(self, src, dst) -> None:
        """The server's frames to a client, with the run's clock set after each serverInfo."""
        held = False  # the server's "time" frames wait until the channels are advertised
        with contextlib.suppress(ConnectionClosed):
            async for message in src:
                if isinstance(message, bytes):
                    if held and message[:1] == bytes([TIME_OPCODE]):
                        continue
                    await dst.send(message)
                    continue
                await dst.send(message)
                op = _op(message) if message.startswith('{"op":"') else None
                if op == "serverInfo" and self.start_ns is not None:
                    await dst.send(time_frame(self.start_ns))
                    held = True
                elif op == "advertise":
                    held = False

    def stop(self) -> None:
        async def close() -> None:
            if self._server is not None:
                self._server.close()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._server.wait_closed(), CLOSE_TIMEOUT)
            # what is still closing (a relay waiting for a close handshake) ends here, inside
            # the loop: a task left to a closed loop would print its traceback
            tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

        if self._thread.is_alive():
            with contextlib.suppress(Exception):
                asyncio.run_coroutine_threadsafe(close(), self._loop).result(
                    timeout=CLOSE_TIMEOUT + 4)
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=5)
        if not self._loop.is_running():
            self._loop.close()


async def _pump(src, dst) -> None:
    """Every frame of src to dst, as it came, until src closes."""
    with contextlib.suppress(ConnectionClosed):
        async for message in src:
            await dst.send(message)
