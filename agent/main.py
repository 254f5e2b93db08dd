"""``formation agent`` and ``python -m agent``: one agent process of a distributed run, or a
host of several agents (agent/host.py)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from agent import options

HELP = "run one agent process of a distributed run (or a host of several agents)"
MODES = ("lockstep", "realtime")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", required=True, help="the run id the world was started with")
    p.add_argument("--id", type=options.agent_ids, action="append", required=True,
                   metavar="IDS", help="this agent's id; several (0-4, 0,3,7, or --id "
                   "repeated) make this process a host of those agents, one Zenoh session "
                   "for all (agent/host.py)")
    options.add_client_args(p, wait=30.0, waits_for="the world to answer")


def run(args: argparse.Namespace) -> int:
    from agent.bus import BusError
    from agent.delays import CLOCKS
    from agent.discovery import NoWorld, fetch_params
    from agent.host import run_agents
    from agent.lifeline import bind_to_parent, watch_stops
    from agent.node import AgentError, Timing
    from agent.protocol import Keys
    from agent.zenoh_bus import ZenohBus

    bind_to_parent()
    watch_stops()
    ids = options.distinct_ids("--id", args.id)
    who = f"agent {ids[0]}" if len(ids) == 1 else f"host of agents {options.id_ranges(ids)}"
    options.use_credentials(args, options.host_principal(ids))
    conf = options.client_setup(args)
    keys = Keys(args.run)
    bus = None
    try:
        bus = ZenohBus.open(conf, args.wait)
        params = fetch_params(bus, keys, args.wait)
        # (a closed run's credentials keep hosts apart already, and its access control may
        # not answer the question: only where the project made the session's configuration)
        if not args.credentials and not args.zenoh_config:
            _not_taken(bus, keys, ids)
        mode = params.run.get("mode", "lockstep")
        if mode not in MODES:
            raise AgentError(f"the world of run '{args.run}' runs in mode {mode!r}, which this "
                             f"agent does not know (it knows {', '.join(MODES)})")
        clock = params.run.get("clock", "monotonic")
        if clock not in CLOCKS:
            raise AgentError(f"the world of run '{args.run}' times messages with the clock "
                             f"{clock!r}, which this agent does not know ({', '.join(CLOCKS)})")
        return run_agents(bus, keys, ids, params.spec, mode, _log,
                          Timing(start_wait=max(args.wait, 60.0)), clock)
    except (AgentError, BusError, NoWorld) as exc:
        print(f"{who}: error: {exc}", file=sys.stderr, flush=True)
        return options.EXIT_FAILED
    finally:
        if bus is not None:
            bus.close()


def _not_taken(bus, keys, ids) -> None:
    """A UsageError if another process of the run already declared one of ``ids`` (two
    hosts whose id lists overlap): an agent runs in one process only."""
    prefix = keys.agent_alive("")
    taken = {int(k[len(prefix):]) for k in bus.present(keys.agent_alive("*"), 5.0)
             if k[len(prefix):].isdigit()}
    if clash := sorted(taken & set(ids)):
        raise options.UsageError(
            f"--id {options.id_ranges(ids)}: agent {', '.join(map(str, clash))} of run "
            f"'{keys.run}' is already taking part in another process (an agent runs in one "
            "process only)")


def _log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = options.Parser(prog="python -m agent", description=HELP)
    add_arguments(parser)
    args = parser.parse_args(argv)
    return options.run_command(lambda: run(args), "agent")
