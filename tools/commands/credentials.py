"""``formation credentials``: the credentials of a closed run, for runs started by hand."""

from __future__ import annotations

import argparse
import sys

from agent.options import DEFAULT_ENDPOINT, UsageError, endpoint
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


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from agent.options import check_run
    from agent.protocol import run_id_for
    from tools.launch.security import SecurityError, for_scenario

    sc = load_scenario(args, runs=False)
    run_id = args.run or run_id_for(sc.name)
    check_run(run_id)
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        raise UsageError(f"--out {out}: not empty; credentials are never overwritten")
    try:
        for_scenario(sc, run_id, out, args.endpoint,
                     tls_addresses=args.tls_address or None)
    except SecurityError as exc:
        raise UsageError(str(exc)) from exc
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write: {exc.strerror}") from exc
    ep = args.endpoint
    print(f"credentials: run '{run_id}', {sc.n} agents, written to {out} (keep it private)\n"
          f"  world:     formation world {args.config} --run {run_id} --credentials {out}\n"
          f"  agent i:   formation agent --run {run_id} --id I --credentials {out}\n"
          f"  recorder:  formation record --run {run_id} --out LOG.mcap --credentials {out}\n"
          f"  viewer:    formation view --run {run_id} --credentials {out}\n"
          f"  (the world listens on {ep}; the others connect there: give --connect to reach "
          "it by another address)", file=sys.stderr)
    return 0
