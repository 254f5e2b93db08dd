"""Command-line pieces every formation-lab command shares: one-line errors with exit status 2,
checked number types, the Zenoh options, and SIGTERM handled like Ctrl-C.

They live on the lowest floor so that ``python -m agent`` and ``python -m world`` need
nothing from ``tools``.
"""

from __future__ import annotations

import argparse
import ipaddress
import math
import re
import signal
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from agent.errors import FormationError

EXIT_USAGE = 2
EXIT_FAILED = 1
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class UsageError(FormationError):
    """A mistake of the user's on the command line; str() is the one line to print."""


class Parser(argparse.ArgumentParser):
    """argparse, with its errors as one line and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def number_type(parse: Callable[[str], Any], ok: Callable[[Any], bool], what: str):
    """An argparse type: ``parse`` the text (int or float), which must satisfy ``ok``."""

    def check(text: str):
        try:
            x = parse(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not (math.isfinite(x) and ok(x)):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return x

    return check


positive_float = number_type(float, lambda x: x > 0, "a number > 0")
non_negative_float = number_type(float, lambda x: x >= 0, "a number >= 0")
agent_id = number_type(int, lambda x: 0 <= x < 2**32, "an agent id (an integer in [0, 2^32))")
at_least_one = number_type(int, lambda x: x >= 1, "an integer >= 1")
tcp_port = number_type(int, lambda x: 0 <= x <= 65535, "a TCP port (0-65535)")


def agent_ids(text: str) -> list[int]:
    """An argparse type: agent ids, one (3), a range (0-4) or a list of them (0-4,7,9-11)."""
    what = ("an agent id (an integer in [0, 2^32)), a range A-B of them (A <= B) or a list, "
            "e.g. 0-4,7")
    out: list[int] = []
    for part in text.split(","):
        lo, dash, hi = part.strip().partition("-")
        try:
            a = int(lo)
            b = int(hi) if dash else a
        except ValueError:
            a, b = -1, -1
        if not (0 <= a <= b < 2**32) or b - a >= 1 << 20:
            raise argparse.ArgumentTypeError(f"expected {what}; got {text[:80]!r}")
        out += range(a, b + 1)
    return out


def distinct_ids(option: str, lists: Sequence[Sequence[int]]) -> list[int]:
    """The ids of several values of ``option``, each once: a UsageError names one given
    twice (two hosts of one run never share an agent)."""
    seen: set[int] = set()
    for ids in lists:
        for i in ids:
            if i in seen:
                raise UsageError(f"{option}: agent {i} is given twice (an agent runs in one "
                                 "process only)")
            seen.add(i)
    return [i for ids in lists for i in ids]


def id_ranges(ids: Sequence[int]) -> str:
    """Sorted ids as ranges, "0-4,7,9-11": how a host is named on a command line and in its
    credentials."""
    s = sorted(ids)
    parts, start = [], 0
    for n in range(1, len(s) + 1):
        if n == len(s) or s[n] != s[n - 1] + 1:
            parts.append(str(s[start]) if start == n - 1 else f"{s[start]}-{s[n - 1]}")
            start = n
    return ",".join(parts)


def host_principal(ids: Sequence[int]) -> str:
    """The principal of a closed run that runs ``ids`` in one process: agent-<i> for one
    agent, host-<ranges> ("host-0-4_7") for several (docs/security.md)."""
    if len(ids) == 1:
        return f"agent-{ids[0]}"
    return "host-" + id_ranges(ids).replace(",", "_")


# Zenoh's own check of an endpoint is its form PROTOCOL/ADDRESS only (tcp/foo and
# tcp/127.0.0.1:99999 pass it, and fail when the session opens, in whichever process opens it):
# the command line checks what the address of each protocol must be, before anything starts.
_ENDPOINT = re.compile(r"^(?P<proto>[a-z][a-z0-9-]*)/(?P<addr>[^?#\s]+)(?P<rest>[?#]\S*)?$")
_HOSTNAME = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                       r"(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$")
IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
OTHER_PROTOCOLS = ("unixsock-stream", "unixpipe", "serial", "vsock")


def _host_port(addr: str) -> str | None:
    """What is wrong with HOST:PORT (None if nothing)."""
    host, sep, port = addr.rpartition(":")
    if not sep or not host:
        return "the address needs a port, HOST:PORT"
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        return f"the port must be a number in 1-65535, got {port[:20]!r}"
    if host.startswith("[") and host.endswith("]"):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            return f"{host[:60]!r} is not an IPv6 address"
        return None
    if not _HOSTNAME.match(host):
        return f"{host[:60]!r} is not a host name or an IPv4 address"
    return None


def endpoint(text: str) -> str:
    """An argparse type: a Zenoh endpoint, e.g. tcp/127.0.0.1:7447."""
    example = "e.g. tcp/127.0.0.1:7447"
    m = _ENDPOINT.match(text)
    if m is None:
        raise argparse.ArgumentTypeError(
            f"expected a Zenoh endpoint PROTOCOL/HOST:PORT, {example}; got {text[:80]!r}")
    proto = m["proto"]
    if proto in IP_PROTOCOLS:
        why = _host_port(m["addr"])
        if why is not None:
            raise argparse.ArgumentTypeError(f"{text[:80]!r}: {why}, {example}")
    elif proto not in OTHER_PROTOCOLS:
        raise argparse.ArgumentTypeError(
            f"{text[:80]!r}: unknown protocol {proto!r}; one of "
            f"{', '.join(IP_PROTOCOLS + OTHER_PROTOCOLS)}, {example}")
    return text


def check_listen(option: str, endpoint: str) -> None:
    """A UsageError unless this machine can listen on ``endpoint`` (tcp, tls, udp or quic:
    HOST:PORT bound and released at once): an address that is not this machine's, or a port
    in use, is one line before any process starts, not the world's failure after."""
    import socket

    proto, _, addr = endpoint.partition("/")
    if proto not in IP_PROTOCOLS:
        return
    host, _, port = addr.partition("#")[0].rpartition(":")
    host = host[1:-1] if host.startswith("[") else host
    kind = socket.SOCK_DGRAM if proto in ("udp", "quic") else socket.SOCK_STREAM
    try:
        infos = socket.getaddrinfo(host, int(port), type=kind)
        family, _, _, _, sockaddr = infos[0]
        with socket.socket(family, kind) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(sockaddr)
    except (OSError, ValueError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        raise UsageError(f"{option} {endpoint}: cannot listen there: {why}") from None


def check_output(option: str, path: str | Path, *, directory: bool = False) -> None:
    """A UsageError unless a file (or, with ``directory``, a directory) can be written at
    ``path``: checked before a run, which would otherwise end by losing what it made. The
    missing directories on the way are made (as writing would make them); whether the
    directory takes a file is tried with a file of its own, removed at once (root's access
    bits say yes to /proc)."""
    import tempfile

    p = Path(path)
    if p.is_dir() and not directory:
        raise UsageError(f"{option} {path}: is a directory; give a file's path")
    if p.exists() and directory and not p.is_dir():
        raise UsageError(f"{option} {path}: is a file; give a directory")
    where = p if directory else p.parent
    try:
        where.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=where):
            pass
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot write in {where}: "
                         f"{exc.strerror or exc}") from None


def add_zenoh_args(p: argparse.ArgumentParser, *, listen_default: bool) -> None:
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", type=endpoint,
                   help="Zenoh endpoint to connect to, e.g. tcp/192.0.2.1:7447" + (
                       "" if listen_default else f" (default {DEFAULT_ENDPOINT})"))
    if listen_default:
        p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                       type=endpoint,
                       help=f"Zenoh endpoint to listen on (default {DEFAULT_ENDPOINT})")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--credentials", metavar="DIR",
                       help="the run's credentials, made by formation credentials: the "
                       "session is authenticated and the run access-controlled "
                       "(docs/security.md)")
    where.add_argument("--zenoh-config", metavar="FILE",
                       help="Zenoh configuration file (JSON5); endpoints given as options "
                       "override its own")


def principal_file(directory: str, principal: str) -> Path:
    """The Zenoh configuration of one principal of a closed run ("world", "agent-<i>",
    "recorder", "viewer") in a directory of credentials."""
    return Path(directory) / f"{principal}.json5"


def use_credentials(args: argparse.Namespace, principal: str) -> None:
    """With --credentials DIR, the principal's own configuration file becomes the session's
    (as with --zenoh-config)."""
    if getattr(args, "credentials", None):
        path = principal_file(args.credentials, principal)
        if not path.is_file():
            raise UsageError(f"--credentials {args.credentials}: no {path.name} there (make "
                             "the run's credentials with formation credentials)")
        args.zenoh_config = str(path)


def add_client_args(p: argparse.ArgumentParser, *, wait: float, waits_for: str) -> None:
    """What a process that joins a run takes: where to connect and how long to wait."""
    add_zenoh_args(p, listen_default=False)
    p.add_argument("--wait", type=positive_float, default=wait, metavar="S",
                   help=f"how long to wait for {waits_for} (default {wait:g} s)")


def add_json_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def zenoh_config(args: argparse.Namespace, mode: str, *, listen: Sequence[str] = ()):
    from agent.bus import BusError
    from agent.zenoh_bus import make_config

    try:
        return make_config(mode, listen=listen, connect=args.connect,
                           config_file=args.zenoh_config)
    except BusError as exc:
        raise UsageError(str(exc)) from exc


def client_setup(args: argparse.Namespace):
    """The Zenoh configuration of a process that connects (agent, recorder, viewer): to the
    default endpoint unless told otherwise; its --run checked first. SIGTERM then unwinds like
    Ctrl-C."""
    check_run(getattr(args, "run", None))
    if not args.connect and not args.zenoh_config:
        args.connect = [DEFAULT_ENDPOINT]
    conf = zenoh_config(args, "client")
    terminate_on_sigterm()
    return conf


def listener_setup(args: argparse.Namespace):
    """The configuration of a process others connect to (world, replay) and where it
    listens."""
    listen = args.listen or ([] if args.zenoh_config else [DEFAULT_ENDPOINT])
    conf = zenoh_config(args, "peer", listen=listen)
    terminate_on_sigterm()
    where = ", ".join(listen) or f"the endpoints of {args.zenoh_config}"
    return conf, where


def terminate_on_sigterm() -> None:
    """SIGTERM unwinds like Ctrl-C, so every ``finally`` closes its Zenoh session."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)


def check_run(run: str | None) -> None:
    """A --run value that is a valid run id, or a UsageError."""
    from agent.protocol import ProtocolError
    from agent.protocol import check_run as valid

    if run is not None:
        try:
            valid(run)
        except ProtocolError as exc:
            raise UsageError(f"--run: {exc}") from exc


def run_command(action: Callable[[], int], prog: str) -> int:
    """Run a command's action: a UsageError is one line and status 2, Ctrl-C status 130."""
    import sys

    try:
        return action()
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
