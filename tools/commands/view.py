"""``formation view``: a live run (or a replay) in Foxglove, served on 127.0.0.1."""

from __future__ import annotations

import argparse
import sys

from agent import options

HELP = ("show a live run (or a replay) in Foxglove: a Foxglove WebSocket server on "
        "127.0.0.1")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", type=options.tcp_port, default=8765,
                   help="WebSocket port on 127.0.0.1 (default 8765; 0 picks a free one)")
    p.add_argument("--run", default=None,
                   help="the run to show (default: the first one heard, then the next)")
    options.add_client_args(p, wait=10.0, waits_for="a run's scenario (params) answer")


def run(args: argparse.Namespace) -> int:
    from agent.bus import BusError
    from tools.live.view import ViewError, run_view

    options.use_credentials(args, "viewer")
    conf = options.client_setup(args)
    try:
        run_view(conf, port=args.port, run=args.run, wait=args.wait,
                 where=", ".join(args.connect) or endpoints(conf, args.zenoh_config))
    except ViewError as exc:
        raise options.UsageError(str(exc)) from exc
    except BusError as exc:
        print(f"view: error: {exc}", file=sys.stderr, flush=True)
        return options.EXIT_FAILED
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the way a viewer ends
        print("view: stopped", file=sys.stderr)
    return 0


def endpoints(conf, path: str | None) -> str:
    """The endpoints a configuration connects to, as a user types them (issue 25: the viewer
    said it waited "at .../viewer.json5", a file, where it meant an endpoint)."""
    import json

    try:
        found = json.loads(conf.get_json("connect/endpoints"))
    except (ValueError, TypeError, AttributeError):
        found = None
    if isinstance(found, list) and found and all(isinstance(e, str) for e in found):
        return ", ".join(found)
    return f"the endpoints in {path}" if path else ""
