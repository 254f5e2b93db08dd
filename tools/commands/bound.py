"""``formation bound``: the epsilon bounds of Theorems 2 and 3, from the values given (--D --d
--M1 --M2) or per pair of a scenario (CONFIG: docs/heterogeneous.md)."""

from __future__ import annotations

import argparse
import json
import math

from agent import bounds
from agent.options import UsageError, at_least_one, non_negative_float, positive_float

HELP = "the epsilon bounds of Theorems 2 and 3 (per pair of a scenario with CONFIG)"
VALUES = ("D", "d", "M1", "M2")
MAX_ROWS = 10_000


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", nargs="?", help="a scenario file (TOML): the table of its pairs, "
                   "each with its own bound (docs/heterogeneous.md); else give --D --d --M1 --M2")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="with CONFIG: override a scenario key (repeatable)")
    # metavars of their own: argparse would show both --D and --d as "D"
    p.add_argument("--D", type=positive_float, metavar="DIST",
                   help="sensing distance D [m] (the RVF acts within it)")
    p.add_argument("--d", type=positive_float, metavar="SAFE",
                   help="safety distance d [m], below D")
    p.add_argument("--M1", type=positive_float, metavar="M1",
                   help="bound M1 of the inner saturation sigma_1 (the speed bound)")
    p.add_argument("--M2", type=positive_float, metavar="M2",
                   help="bound M2 of the outer saturation sigma_2, with 2 M1 < M2")
    p.add_argument("--alpha", type=non_negative_float, default=0.0,
                   help="M1bar = M1 + alpha (default 0)")
    p.add_argument("--rho", type=at_least_one, help="agents at risk of collision with one "
                   "agent; all rho from 1 to n-1 when omitted")
    p.add_argument("--n", type=at_least_one, default=10,
                   help="number of agents for the table of rho (default 10)")
    p.add_argument("--json", action="store_true",
                   help="print the bounds (with CONFIG: the pairs' table) as one JSON object")


def run(args: argparse.Namespace) -> int:
    given = [f"--{v}" for v in VALUES if getattr(args, v) is not None]
    if args.config is not None:
        if given:
            raise UsageError(f"{' '.join(given)}: give a CONFIG or --D --d --M1 --M2, not both")
        return run_config(args)
    if args.overrides:
        raise UsageError("--set: only with a CONFIG")
    if len(given) < len(VALUES):
        missing = [f"--{v}" for v in VALUES if getattr(args, v) is None]
        raise UsageError(f"{' '.join(missing)}: needed without a CONFIG (or give a scenario "
                         "file for its per-pair table)")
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


def run_config(args: argparse.Namespace) -> int:
    """The per-pair table of a scenario and each agent's smallest epsilon."""
    from world import pair_bounds
    from world.options import load_scenario

    args.method = None
    sc = load_scenario(args, runs=False)
    t = pair_bounds.table(sc)
    if args.json:
        print(json.dumps({"scenario": sc.name, "method": sc.control.method,
                          **pair_bounds.to_json(t)}))
        return 0
    P = len(t.i)
    note = ("" if sc.control.method == "rvf" else
            f"; the scenario's method is {sc.control.method}, the bounds are RVF's")
    print(f"{sc.name}: {sc.n} agents, {P} pair{'' if P == 1 else 's'}. Theorem 2 per pair "
          "(docs/heterogeneous.md, H6): (eps_a + eps_b) / 2 > K_ab / d_ab^2, K_ab of the "
          "pair's mean M1bar and M2 at D_ab = min(D_a, D_b)" + note)
    if not P:
        return 0
    print(f"  {'d_ab':>6} {'D_ab':>6} {'required':>9} {'set':>9} {'margin':>7}"
          f"{'  a_max stops' if t.stops is not None else ''}  pairs")
    for rows, count in t.kinds():
        k = rows[0]
        stop = ("" if t.stops is None else "  yes        " if t.stops[k] else "  NO         ")
        print(f"  {t.d_ab[k]:6.3g} {t.D_ab[k]:6.3g} {t.required[k]:9.4g} {t.mean[k]:9.4g} "
              f"{t.margin[k]:6.3f}x{stop}  {count}: {pair_names(t, rows)}")
    bad = int((t.mean <= t.required).sum())
    print(f"{bad} of {P} pairs not above their bound" if bad else
          f"every pair above its bound (the smallest margin {t.margin.min():.3f}x)")
    print("The smallest per-agent epsilons, each agent covering its worst pair "
          '(epsilon = "auto" with epsilon_margin = 1):')
    groups: dict[tuple[float, float], list[int]] = {}
    for k, x in enumerate(t.ids):
        groups.setdefault((float(t.agent_required[k]), float(t.agent_set[k])), []).append(x)
    for (need, have), who in sorted(groups.items()):
        names = ", ".join(map(str, who[:8])) + (f" and {len(who) - 8} more" if len(who) > 8
                                                else "")
        print(f"  epsilon > {need:.4g} (set {have:.4g}): agent{'s' if len(who) > 1 else ''} "
              f"{names}")
    return 0


def pair_names(t, rows) -> str:
    from world import pair_bounds

    return pair_bounds.pair_names(t, rows)
