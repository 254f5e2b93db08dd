"""``formation sweep --cluster ADDRESS``: the sweep's chunks on an existing Dask distributed
scheduler.

Dask is an optional extra (``pip install -e '.[cluster]'``): nothing here imports it before
``connect``. The workers must have formation-lab installed (they import
``tools.sweep.engine.run_chunk`` to run a chunk); the scenarios travel with the chunks, so
they need no copy of the scenario file. A worker that dies has its tasks rescheduled by the
scheduler on the workers left; the sweep writes each row once whatever runs twice
(``tools.sweep.run.Rows``).
"""

from __future__ import annotations

import importlib.util
import logging
import socket
import uuid
from collections.abc import Sequence
from typing import Any

from tools.sweep.engine import run_chunk
from tools.sweep.grid import Chunk, ChunkDone, SweepError

PROBE_TIMEOUT = 3.0  # [s] for the scheduler's port to accept a TCP connection
CONNECT_TIMEOUT = 5.0  # [s] for the Dask handshake once it has
INSTALL = "pip install -e '.[cluster]'"


def available() -> bool:
    return importlib.util.find_spec("distributed") is not None


def probe(address: str, timeout: float = PROBE_TIMEOUT) -> None:
    """Fail fast, before Dask's client retries for its whole timeout: nothing listening on the
    port (refused at once), an unknown host, or no answer within ``timeout``."""
    from distributed.comm.addressing import get_address_host_port

    host, port = get_address_host_port(address)
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except socket.gaierror as exc:
        raise SweepError(f"--cluster {address}: unknown host {host!r} ({exc.strerror})") from None
    except TimeoutError:
        raise SweepError(f"--cluster {address}: no answer within {timeout:g} s") from None
    except OSError as exc:
        raise SweepError(f"--cluster {address}: cannot connect: "
                         f"{exc.strerror or exc}; is a Dask scheduler listening there?") from None


def check_address(address: str) -> str:
    """The address, normalised (``127.0.0.1:8786`` -> ``tcp://127.0.0.1:8786``), or a
    SweepError saying what is wrong with it. Checked before any Client exists: a Client that
    failed on a malformed address hangs in its finaliser at exit."""
    from distributed.comm.addressing import get_address_host_port, parse_address

    where = f"--cluster {address}"
    try:
        scheme, _ = parse_address(address)
        if scheme not in ("tcp", "tls"):
            raise ValueError(f"scheme {scheme!r} is not one of tcp://, tls://")
        host, port = get_address_host_port(address)
    except (ValueError, TypeError) as exc:
        raise SweepError(f"{where}: not a scheduler address ({exc}); expected e.g. "
                         "tcp://127.0.0.1:8786") from None
    if not host or not 0 < port < 65536:
        raise SweepError(f"{where}: expected HOST:PORT with a port in 1-65535, e.g. "
                         "tcp://127.0.0.1:8786")
    return f"{scheme}://{host if ':' not in host else f'[{host}]'}:{port}"


def connect(address: str, timeout: float = CONNECT_TIMEOUT):
    """A ``distributed.Client`` of the scheduler at ``address``; SweepError (one line) when
    Dask is not installed, the address is malformed or nobody answers there in time."""
    if not available():
        raise SweepError(f"--cluster needs Dask, an optional extra: {INSTALL}")
    address = check_address(address)
    probe(address)
    # The client logs reconnection attempts and closing noise on stderr: the sweep says what
    # matters in its own lines.
    logging.getLogger("distributed").setLevel(logging.CRITICAL)
    from distributed import Client

    try:
        return Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise SweepError(f"--cluster {address}: cannot reach a Dask scheduler there: "
                         f"{msg}") from None


def slots(client: Any) -> int:
    """How many chunks the cluster runs at once (its workers' threads)."""
    return max(1, sum(client.nthreads().values()))


def run_chunks(client: Any, chunks: Sequence[Chunk], max_batch: int,
               done: ChunkDone) -> None:
    """Submit every chunk and hand ``done`` each one's rows (or its exception) as it comes
    back. Ctrl-C cancels what the cluster has not finished."""
    from distributed import as_completed

    sweep_id = uuid.uuid4().hex[:12]  # keys of this sweep's tasks, apart from other clients'
    futures = {client.submit(run_chunk, c, max_batch, key=f"formation-sweep-{sweep_id}-{c.index}",
                             pure=False): c for c in chunks}
    try:
        for fut in as_completed(futures, loop=client.loop):
            chunk = futures[fut]
            try:
                result = fut.result()
            except Exception as exc:  # a chunk that failed (or killed 3 workers) is reported
                result = exc
            done(chunk, result)
            fut.release()
    except KeyboardInterrupt:
        client.cancel(list(futures))
        raise
