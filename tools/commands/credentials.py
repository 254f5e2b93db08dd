"""``formation credentials``: the credentials of a closed run, for runs started by hand."""

from __future__ import annotations

import argparse
import sys

from agent.options import DEFAULT_ENDPOINT, UsageError, agent_ids, distinct_ids, endpoint
from world.options import add_scenario_args, load_scenario

HELP = ("write the credentials of a closed run of a scenario (one user per agent, the world, "
        "a recorder and a viewer; optionally TLS certificates) for formation world/agent/"
        "record/view/replay --credentials DIR")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_args(p, run_options=False)
    p.add_argument("--out", required=True, metavar="DIR",
                   help="a new directory (mode 0700) for the credentials")
    p.add_argument("--run", default=None, help="the run id (default: from the scenario's name)")
    p.add_argument("--endpoint", default=DEFAULT_ENDPOINT, metavar="ENDPOINT", type=endpoint,
                   help="where the world will listen and the others connect, e.g. "
                   f"tls/192.0.2.10:7447 (default {DEFAULT_ENDPOINT})")
    p.add_argument("--tls-address", action="append", default=[], metavar="ADDRESS",
                   help="make a CA and certificates for mutual TLS; the world's certificate "
                   "names this address (repeatable); the endpoint must then be tls/...")
    p.add_argument("--host", action="append", default=[], metavar="IDS", type=agent_ids,
                   help="credentials for a process that hosts these agents (e.g. 0-24, for "
                   "formation agent --id 0-24): allowed exactly their keys (repeatable; no "
                   "agent in two hosts)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from agent.options import check_run, id_ranges
    from agent.protocol import run_id_for
    from tools.launch.security import SecurityError, for_scenario

    sc = load_scenario(args, runs=False)
    run_id = args.run or run_id_for(sc.name)
    check_run(run_id)
    distinct_ids("--host", args.host)  # two hosts that share an agent: one line, status 2
    for ids in args.host:
        if missing := sorted(set(ids) - set(sc.ids)):
            raise UsageError(f"--host {id_ranges(ids)}: {args.config} has no agent "
                             f"{', '.join(map(str, missing[:5]))}")
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        raise UsageError(f"--out {out}: not empty; credentials are never overwritten")
    try:
        for_scenario(sc, run_id, out, args.endpoint,
                     tls_addresses=args.tls_address or None, hosts=args.host)
    except SecurityError as exc:
        raise UsageError(str(exc)) from exc
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write: {exc.strerror}") from exc
    ep = args.endpoint
    print(f"credentials: run '{run_id}', {sc.n} agents, written to {out} (keep it private)\n"
          f"  world:     formation world {args.config} --run {run_id} --credentials {out}\n"
          f"  agent i:   formation agent --run {run_id} --id I --credentials {out}\n"
          + "".join(f"  host:      formation agent --run {run_id} --id {id_ranges(ids)} "
                    f"--credentials {out}\n" for ids in args.host) +
          f"  recorder:  formation record --run {run_id} --out LOG.mcap --credentials {out}\n"
          f"  viewer:    formation view --run {run_id} --credentials {out}\n"
          f"  (the world listens on {ep}; the others connect there: give --connect to reach "
          "it by another address)", file=sys.stderr)
    return 0
