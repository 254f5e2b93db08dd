"""``formation replay``: a run's logged messages back on Zenoh, at their recorded pace."""

from __future__ import annotations

import argparse
import sys

from agent import options

HELP = "publish a run's logged messages on Zenoh again, at their recorded pace"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="an MCAP log written by formation launch or simulate --record")
    p.add_argument("--speed", type=options.positive_float, default=1.0, metavar="X",
                   help="seconds of sim time per second of wall-clock time (default 1)")
    p.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                       type=options.endpoint,
                       help="listen as a Zenoh peer, as a world does, for consumers to "
                       f"connect to (default {options.DEFAULT_ENDPOINT})")
    where.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       type=options.endpoint,
                       help="join a Zenoh router or peer as a client instead")
    creds = p.add_mutually_exclusive_group()
    creds.add_argument("--credentials", metavar="DIR",
                       help="credentials of a closed run (formation credentials): the replay "
                       "then admits the run's principals only, as its world would")
    creds.add_argument("--zenoh-config", metavar="FILE",
                       help="Zenoh configuration file (JSON5); endpoints given as options "
                       "override its own")
    p.add_argument("--wait-subscriber", action="store_true",
                   help="start publishing once a subscriber matches (gives up after 30 s)")


def run(args: argparse.Namespace) -> int:
    from agent.bus import BusError
    from tools.live.replay import ReplayError, run_replay
    from tools.log import reader as logread

    options.use_credentials(args, "world")
    if args.connect:
        conf = options.client_setup(args)
        where = "connected to " + ", ".join(args.connect)
    else:
        conf, where = options.listener_setup(args)
        where = "listening on " + where
    try:
        stats = run_replay(args.log, conf, speed=args.speed, loop=args.loop,
                           wait_subscriber=args.wait_subscriber, where=where)
    except logread.LogError as exc:
        raise options.UsageError(str(exc)) from exc
    except (ReplayError, BusError) as exc:
        print(f"replay: error: {exc}", file=sys.stderr, flush=True)
        return options.EXIT_FAILED
    print(f"replay: published {stats['messages']} messages on {stats['keys']} keys of run "
          f"'{stats['run']}'", file=sys.stderr)
    return 0
