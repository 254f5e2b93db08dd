"""``formation world`` and ``python -m world``: the world process of a distributed run."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence

from agent import options
from world.options import add_scenario_args, load_scenario, warn

HELP = "run the world process of a distributed run"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_args(p)
    p.add_argument("--run", default=None, help="run id (default: the scenario's name); "
                   "agents join with the same --run")
    options.add_zenoh_args(p, listen_default=True)
    p.add_argument("--events", action="store_true",
                   help="print progress and the summary as JSON lines (for the launcher)")
    options.add_json_flag(p)
    p.add_argument("--expect-recorder", action="store_true",
                   help="also wait for a recorder (formation record) before starting")
    p.add_argument("--clock", choices=("monotonic", "wall"), default="monotonic",
                   help="the clock messages are timed with, to measure real delays: "
                   "monotonic (default; one host) or wall (several hosts: as good as their "
                   "clock synchronisation)")


def run(args: argparse.Namespace) -> int:
    from agent.bus import BusError
    from agent.lifeline import bind_to_parent
    from agent.protocol import Keys, run_id_for
    from agent.zenoh_bus import ZenohBus
    from world.node import WorldNode, WorldTiming, serve_run
    from world.summary import format_summary

    bind_to_parent()
    sc = load_scenario(args)
    if args.save:
        options.check_output("--save", args.save)
    warn(sc)
    run_id = args.run or run_id_for(sc.name)
    options.check_run(run_id)
    options.use_credentials(args, "world")
    conf, where = options.listener_setup(args)
    if not args.events:
        print(f"world: run '{run_id}', {sc.n} agents, mode {args.mode}, listening on "
              f"{where}; start each agent with: formation agent --run {run_id} --id ID "
              "--connect ENDPOINT", file=sys.stderr)

    def report(ev: dict) -> None:
        if args.events and not lost[0]:
            try:
                print(json.dumps(ev), flush=True)
            except (BrokenPipeError, ValueError):  # the launcher is gone: stop telling it
                lost[0] = True
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())

    lost = [False]

    try:
        bus = ZenohBus.open(conf)
    except BusError as exc:
        print(f"world: error: {exc}", file=sys.stderr)
        return options.EXIT_FAILED
    try:
        node = WorldNode(bus, Keys(run_id), sc, args.mode, report, args.expect_recorder,
                         WorldTiming(start_timeout=args.start_timeout), args.clock)
        rc, summary = serve_run(node, report, save=args.save)
    finally:
        bus.close()
    if summary is not None and not args.events:
        summary["security"] = _security(args)
        print(json.dumps(summary) if args.json else format_summary(summary))
    return rc


def _security(args: argparse.Namespace) -> str:
    """What protects a world started by hand (docs/security.md); formation launch says its own."""
    if args.credentials:
        return "closed: authenticated sessions, per-agent access control"
    if args.zenoh_config:
        return f"as configured by --zenoh-config {args.zenoh_config}"
    return "open (--insecure): anyone who reaches the endpoint can take part"


def main(argv: Sequence[str] | None = None) -> int:
    parser = options.Parser(prog="python -m world", description=HELP)
    add_arguments(parser)
    args = parser.parse_args(argv)
    return options.run_command(lambda: run(args), "world")
