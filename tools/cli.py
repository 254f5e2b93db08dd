"""The ``formation`` command: one subcommand per job.

Every user mistake (a bad scenario, a bad option value) ends in one line on stderr,
``formation: error: ...``, and exit status 2; never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from agent import bounds
from agent.params import METHODS

EXIT_USAGE = 2


class UsageError(Exception):
    """A mistake of the user's; str() is the one line to print."""


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors as one line and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _positive_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return x


def _non_negative_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not (math.isfinite(x) and x >= 0):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return x


def _rho(text: str) -> int:
    try:
        x = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if x < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return x


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="formation", description=(
        "formation-lab: formation control by nested saturations with collision avoidance by "
        "repulsive vector fields, as a reference simulator and as distributed processes."))
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sim = sub.add_parser("simulate", help="run a scenario on the reference simulator")
    sim.add_argument("config", help="scenario file (TOML), e.g. configs/paper_two_agents.toml")
    sim.add_argument("--method", choices=METHODS, help="override the scenario's method")
    sim.add_argument("--set", dest="overrides", action="append", default=[],
                     metavar="KEY=VALUE", help="override a scenario key, e.g. "
                     "controller.epsilon=10 (repeatable)")
    sim.add_argument("--plots", metavar="DIR", help="write the paper-style figures (PNG) here")
    sim.add_argument("--json", action="store_true", help="print the summary as one JSON object")

    bnd = sub.add_parser("bound", help="the epsilon bounds of Theorems 2 and 3")
    bnd.add_argument("--D", type=_positive_float, required=True, help="sensing distance")
    bnd.add_argument("--d", type=_positive_float, required=True, help="safety distance")
    bnd.add_argument("--M1", type=_positive_float, required=True)
    bnd.add_argument("--M2", type=_positive_float, required=True)
    bnd.add_argument("--alpha", type=_non_negative_float, default=0.0,
                     help="M1bar = M1 + alpha (default 0)")
    bnd.add_argument("--rho", type=_rho, help="agents at risk of collision with one agent; "
                     "all rho from 1 to n-1 when omitted")
    bnd.add_argument("--n", type=_rho, default=10,
                     help="number of agents for the table of rho (default 10)")
    bnd.add_argument("--json", action="store_true")
    return parser


# --------------------------------------------------------------------------------------------


def cmd_simulate(args: argparse.Namespace) -> int:
    from world import metrics, scenario, simulator

    try:
        sc = scenario.load(args.config, args.overrides, method=args.method)
    except scenario.ScenarioError as exc:
        raise UsageError(str(exc)) from None
    for w in sc.warnings:
        print(f"formation: warning: {sc.path}: {w}", file=sys.stderr)
    traj = simulator.simulate(sc, progress=_progress_bar("simulating"))
    summary = metrics.summarize(traj, sc)
    if args.plots:
        from tools import plots

        try:
            written = plots.write_figures(traj, sc, args.plots)
        except OSError as exc:
            raise UsageError(f"--plots {args.plots}: cannot write figures: {exc}") from None
        summary["plots"] = [str(p) for p in written]
    print(json.dumps(summary) if args.json else format_summary(summary))
    return 0


def format_summary(s: dict[str, Any]) -> str:
    """The readable summary of a run."""
    lines = [f"{s['scenario']}: method {s['method']}, {s['agents']} agents, {s['steps']} steps "
             f"of {s['dt']:g} s ({s['duration']:g} s), epsilon {s['epsilon']:.4g}"]
    if s["min_distance"] is not None:
        a, b = s["min_distance_pair"]
        lines.append(f"  min distance      {s['min_distance']:.4f} m, agents {a}-{b} at "
                     f"t = {s['min_distance_time']:.2f} s")
    if s["collisions"]:
        lines.append(f"  collisions        {len(s['collisions'])} pair(s) came within d: "
                     + ", ".join(f"{c['pair'][0]}-{c['pair'][1]} at {c['first_time']:.2f} s "
                                 f"(min {c['min_distance']:.3f} m)" for c in s["collisions"]))
    else:
        lines.append("  collisions        none (every pair stayed farther than d)")
    if s["converged"]:
        conv = f"converged (< {s['convergence_tol']:g} m) at t = {s['convergence_time']:.2f} s"
    else:
        conv = f"not converged (tolerance {s['convergence_tol']:g} m)"
    lines.append(f"  formation error   {s['final_formation_error']:.3g} m at the end; {conv}")
    lines.append(f"  shape error       {s['shape_error']:.3g} m from the formation the c_ji "
                 "describe")
    ux, uy = s["max_abs_u_xy"]
    lines.append(f"  max |u|           {s['max_abs_u']:.4f} (x {ux:.4f}, y {uy:.4f}); "
                 f"max ||u|| {s['max_norm_u']:.4f}; a_max bound active {s['amax_active_time']:.2f} s")
    lines.append(f"  max speed         {s['max_speed']:.4f} m/s")
    lines.append(f"  on/off switches   {s['rvf_switches']} (delta_ij, each agent's view)")
    for key in ("messages_lost",):
        if s.get(key) and any(s[key].values()):
            lines.append("  messages lost     " + ", ".join(f"{k} {v}" for k, v in s[key].items()))
    if s.get("plots"):
        lines.append(f"  figures           {len(s['plots'])} written to "
                     f"{_common_dir(s['plots'])}")
    for w in s["warnings"]:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)


def _common_dir(paths: Sequence[str]) -> str:
    import os.path

    return os.path.dirname(paths[0]) if paths else ""


def _progress_bar(label: str):
    """A progress callback that draws on stderr when it is a terminal, and otherwise nothing."""
    if not sys.stderr.isatty():
        return None
    state = {"last": -1}

    def show(done: int, total: int) -> None:
        pct = 100 * done // max(total, 1)
        if pct != state["last"]:
            state["last"] = pct
            end = "\n" if done >= total else ""
            print(f"\r{label}: {pct:3d}% ({done}/{total} steps)", end=end, file=sys.stderr,
                  flush=True)

    return show


def cmd_bound(args: argparse.Namespace) -> int:
    if args.d >= args.D:
        raise UsageError(f"--d {args.d:g}: the safety distance must be below D = {args.D:g}")
    t2 = bounds.theorem2(args.D, args.d, args.M1, args.M2, args.alpha)
    rhos = [args.rho] if args.rho else list(range(1, args.n))
    rows = [(r, bounds.theorem3(args.D, args.d, args.M1, args.M2, r, args.alpha)) for r in rhos]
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


COMMANDS = {"simulate": cmd_simulate, "bound": cmd_bound}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except UsageError as exc:
        print(f"formation: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("formation: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
