"""``formation ring``: write a swarm scenario (N agents on a ring, a third of a turn)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agent.options import UsageError, at_least_one, positive_float

HELP = "write a swarm scenario: N agents on a ring, each sent a third of the ring away"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n", type=at_least_one, required=True, help="number of agents (>= 3)")
    p.add_argument("--out", required=True, metavar="FILE.toml", help="the scenario to write")
    p.add_argument("--spacing", type=positive_float, default=2.0,
                   help="distance between ring neighbours [m] (default 2; must exceed D = 1)")
    p.add_argument("--duration", type=positive_float, default=60.0, help="[s] (default 60)")
    p.add_argument("--chord", type=at_least_one, default=None,
                   help="each agent also listens to the agent this many places behind it "
                   "(default about N / 7)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing file")


def run(args: argparse.Namespace) -> int:
    from tools.swarm import ring_scenario

    if args.n < 3:
        raise UsageError(f"--n {args.n}: a ring needs at least 3 agents")
    if args.chord is not None and args.chord >= args.n:
        raise UsageError(f"--chord {args.chord}: must be below --n {args.n}")
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise UsageError(f"--out {out}: a file is already there; add --overwrite to replace it")
    try:
        out.write_text(ring_scenario(args.n, spacing=args.spacing, duration=args.duration,
                                     chord=args.chord, name=out.stem))
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write: {exc.strerror}") from exc
    print(f"ring: wrote {out} ({args.n} agents)", file=sys.stderr)
    return 0
