"""Command-line pieces of the commands that take a scenario (simulate, world, launch, sweep):
its options, loading it with one-line errors (a run whose record would not fit in this
machine's memory among them), and its warnings."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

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


MANY_AGENTS = 1000  # a scenario's checks take seconds from here on: say so before them


def load_scenario(args: argparse.Namespace, *, runs: bool = True,
                  check: Callable[[Scenario], None] | None = None) -> Scenario:
    """The scenario of ``args.config`` with its overrides; a ScenarioError is a UsageError.
    With ``runs`` (the scenario is to be run here), a run whose record would not fit in the
    memory this machine has available is one too. ``check`` (a command's own, raising a
    UsageError) runs with these, before the paper's assumptions are checked: a refusal comes
    at once, however many agents."""
    from world import scenario

    def checked(sc: Scenario) -> None:
        if check is not None:
            check(sc)
        if runs:
            check_memory(sc)
        if sc.n >= MANY_AGENTS:
            print(f"formation: {sc.path}: {sc.n} agents: checking the paper's assumptions "
                  "(their work grows as n^3)...", file=sys.stderr, flush=True)

    try:
        return scenario.load(args.config, args.overrides, method=args.method, checked=checked)
    except scenario.ScenarioError as exc:
        raise UsageError(str(exc)) from exc


def check_memory(sc: Scenario) -> None:
    """A UsageError when the run's trajectory and summary would need more memory than this
    machine has available (a MemoryError, or the kernel's OOM killer, at some step)."""
    from world.metrics import memory_needed

    need, have = memory_needed(sc.n, sc.steps), available_memory()
    if have is not None and need > have:
        raise UsageError(
            f"{sc.path}: scenario.duration: {sc.n} agents over {sc.steps:,} steps (duration "
            f"{sc.duration:g} s / dt {sc.dt:g} s) need about {_size(need)} of memory for the "
            f"run's record and summary, and this machine has {_size(have)} available; "
            "shorten scenario.duration, lengthen scenario.dt or use fewer agents")


def meminfo_mb(name: str) -> float | None:
    """A field of /proc/meminfo in MB (None where it cannot be read)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith(name + ":"):
                return int(line.split()[1]) / 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def available_memory() -> int | None:
    """Bytes of memory available to a new run here (MemAvailable), None if unknown."""
    mb = meminfo_mb("MemAvailable")
    return None if mb is None else int(mb * 2**20)


def _size(n: float) -> str:
    for unit in ("bytes", "KB", "MB", "GB", "TB"):
        if n < 1024:
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PB"


def warn(sc: Scenario) -> None:
    """The paper's assumptions the scenario breaks, one line each on stderr."""
    for w in sc.warnings:
        print(f"formation: warning: {sc.path}: {w}", file=sys.stderr)
