"""Command-line pieces of the commands that take a scenario (simulate, world, launch, sweep):
its options, loading it with one-line errors, and its warnings."""

from __future__ import annotations

import argparse
import sys

from agent.options import UsageError, positive_float
from agent.params import METHODS
from world.scenario import Scenario


def add_scenario_args(p: argparse.ArgumentParser, *, run_options: bool = True) -> None:
    """The scenario file, --method and --set; with ``run_options`` also what a distributed run
    takes (--mode, --save, --start-timeout)."""
    p.add_argument("config", help="scenario file (TOML), e.g. configs/paper_two_agents.toml")
    p.add_argument("--method", choices=METHODS, help="override the scenario's method")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="override a scenario key, e.g. "
                   "controller.epsilon=10 (repeatable)")
    if not run_options:
        return
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep (deterministic, default) or realtime (one step per dt "
                   "of wall-clock time)")
    p.add_argument("--save", metavar="PATH.npz",
                   help="write the whole trajectory (bit-exact arrays) to this file")
    p.add_argument("--start-timeout", type=positive_float, default=60.0, metavar="S",
                   help="how long to wait for every agent to be ready (default 60 s)")


def load_scenario(args: argparse.Namespace) -> Scenario:
    """The scenario of ``args.config`` with its overrides; a ScenarioError is a UsageError."""
    from world import scenario

    try:
        return scenario.load(args.config, args.overrides, method=args.method)
    except scenario.ScenarioError as exc:
        raise UsageError(str(exc)) from exc


def warn(sc: Scenario) -> None:
    """The paper's assumptions the scenario breaks, one line each on stderr."""
    for w in sc.warnings:
        print(f"formation: warning: {sc.path}: {w}", file=sys.stderr)
