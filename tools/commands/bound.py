"""``formation bound``: the epsilon bounds of Theorems 2 and 3."""

from __future__ import annotations

import argparse
import json
import math

from agent import bounds
from agent.options import UsageError, at_least_one, non_negative_float, positive_float

HELP = "the epsilon bounds of Theorems 2 and 3"
MAX_ROWS = 10_000


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--D", type=positive_float, required=True, help="sensing distance")
    p.add_argument("--d", type=positive_float, required=True, help="safety distance")
    p.add_argument("--M1", type=positive_float, required=True)
    p.add_argument("--M2", type=positive_float, required=True)
    p.add_argument("--alpha", type=non_negative_float, default=0.0,
                   help="M1bar = M1 + alpha (default 0)")
    p.add_argument("--rho", type=at_least_one, help="agents at risk of collision with one "
                   "agent; all rho from 1 to n-1 when omitted")
    p.add_argument("--n", type=at_least_one, default=10,
                   help="number of agents for the table of rho (default 10)")
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    if args.d >= args.D:
        raise UsageError(f"--d {args.d:g}: the safety distance must be below D = {args.D:g}")
    if args.rho is None and args.n > MAX_ROWS:
        raise UsageError(f"--n {args.n}: a table of at most {MAX_ROWS} agents; give --rho for "
                         "one value")
    t2 = bounds.theorem2(args.D, args.d, args.M1, args.M2, args.alpha)
    rhos = [args.rho] if args.rho else list(range(1, args.n))
    rows = [(r, bounds.theorem3(args.D, args.d, args.M1, args.M2, r, args.alpha)) for r in rhos]
    if not all(math.isfinite(b) for b in (t2, *(b for _, b in rows))):
        raise UsageError(f"--D {args.D:g} --d {args.d:g} --M1 {args.M1:g} --M2 {args.M2:g}: "
                         "the bounds overflow (not finite numbers); give smaller values")
    if args.json:
        print(json.dumps({"theorem2": t2, "theorem3": {str(r): b for r, b in rows},
                          "M1bar": args.M1 + args.alpha}))
        return 0
    print(f"D = {args.D:g}, d = {args.d:g}, M1 = {args.M1:g}, M2 = {args.M2:g}, "
          f"alpha = {args.alpha:g} (M1bar = {args.M1 + args.alpha:g})")
    print(f"Theorem 2 (two agents):  epsilon > {t2:.4f}")
    print("Theorem 3 (rho agents within D of one agent):")
    for r, b in rows:
        print(f"  rho = {r:2d}:  epsilon > {b:.4f}")
    return 0
