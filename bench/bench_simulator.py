"""Reference simulator speed, with the cost of its core computations for comparison.

Run from the repository root:

    python bench/bench_simulator.py [--repeat 3] [CONFIG ...]

For each scenario (default: the two paper scenarios, full durations) it times
``world.simulator.simulate`` and, on the same number of agent-steps, two baselines:

- ``control only``: ``agent.control.control`` called n x steps times, each agent with a fixed
  local view of the scenario's size (its neighbours with their labels, the n - 1 other
  positions), taken from the initial state;
- ``dynamics only``: ``world.dynamics.step`` called ``steps`` times on (n, 2) arrays.

The difference between the simulator and the two baselines is the simulator's own overhead
(message routing through the latency model, brains, recording the trajectory). Each figure is
the best of ``--repeat`` repetitions. Nothing here touches the network.

The machine may be shared: the script first waits (up to ``--wait-quiet`` s) for other
processes to leave the CPUs idle, prints a speed probe (a fixed pure-Python loop) at the
start and the end, and reports how much CPU other processes used during the timed
repetitions.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from machine import busy_seconds, cpu_model, git_state, quiet_start, speed_probe  # noqa: E402

from agent.control import control
from agent.formation import Neighbour
from world import dynamics, simulator
from world import scenario as scenario_mod

ROOT = Path(__file__).resolve().parents[1]

DEFAULT_CONFIGS = ("configs/paper_two_agents.toml", "configs/paper_ten_agents.toml")


TICK = os.sysconf("SC_CLK_TCK")
FOREIGN: list[float] = []  # other processes' CPU during each timed repetition [cores]


def best_of(repeat: int, fn: Callable[[], object]) -> float:
    best = float("inf")
    for _ in range(repeat):
        b0, o0 = busy_seconds(), time.process_time()
        t0 = time.perf_counter()
        fn()
        wall = time.perf_counter() - t0
        FOREIGN.append(max(0.0, busy_seconds() - b0 - (time.process_time() - o0)) / wall)
        best = min(best, wall)
    return best


def control_only(sc: scenario_mod.Scenario) -> Callable[[], None]:
    """n x steps calls of the control law, each agent with a fixed view of the right size."""
    z, v = sc.initial_state()
    z0, v0 = z.tolist(), v.tolist()  # Python floats, as the brains get them
    index = {a: k for k, a in enumerate(sc.ids)}
    views = []
    for k, a in enumerate(sc.ids):
        nbrs = [Neighbour(tuple(z0[index[j]]), tuple(v0[index[j]]), c)
                for j, c in sc.neighbours_of(a)]
        others = [tuple(z0[m]) for m in range(sc.n) if m != k]
        views.append((tuple(z0[k]), tuple(v0[k]), nbrs, others))
    p, steps = sc.control, sc.steps

    def run() -> None:
        for _ in range(steps):
            for z, v, nbrs, others in views:
                control(z, v, nbrs, others, p)

    return run


def dynamics_only(sc: scenario_mod.Scenario) -> Callable[[], None]:
    z0, v0 = sc.initial_state()
    u = np.full((sc.n, 2), 0.1)
    dt, steps = sc.dt, sc.steps

    def run() -> None:
        z, v = z0, v0
        for _ in range(steps):
            z, v = dynamics.step(z, v, u, dt)

    return run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("configs", nargs="*", default=list(DEFAULT_CONFIGS))
    ap.add_argument("--repeat", type=int, default=3, help="repetitions; the best is kept")
    ap.add_argument("--wait-quiet", type=float, default=120.0, metavar="S",
                    help="wait up to S seconds for other processes to leave the CPUs idle "
                    "(default %(default)s)")
    args = ap.parse_args(argv)

    print(f"Python {platform.python_version()} ({platform.python_implementation()}), "
          f"numpy {np.__version__}")
    print(f"CPU: {cpu_model()}, {os.cpu_count()} logical cores")
    print(f"best of {args.repeat} repetitions; {time.strftime('%Y-%m-%d %H:%M:%S %Z')}; "
          f"formation-lab {git_state()}")
    probe0 = quiet_start(args.wait_quiet)
    print()
    header = (f"{'scenario':<18} {'what':<15} {'agents':>6} {'steps':>6} {'wall s':>8} "
              f"{'steps/s':>9} {'us/agent-step':>14}")
    print(header)
    print("-" * len(header))
    for path in args.configs:
        sc = scenario_mod.load(ROOT / path if not Path(path).is_absolute() else path)
        n, steps = sc.n, sc.steps
        rows = [
            ("simulate", best_of(args.repeat, lambda sc=sc: simulator.simulate(sc))),
            ("control only", best_of(args.repeat, control_only(sc))),
            ("dynamics only", best_of(args.repeat, dynamics_only(sc))),
        ]
        for what, wall in rows:
            print(f"{sc.name:<18} {what:<15} {n:>6} {steps:>6} {wall:>8.3f} "
                  f"{steps / wall:>9.0f} {1e6 * wall / (n * steps):>14.2f}")
        sim, ctl, dyn = (w for _, w in rows)
        over = sim - ctl - dyn
        print(f"{sc.name:<18} {'overhead':<15} {n:>6} {steps:>6} {over:>8.3f} {'':>9} "
              f"{1e6 * over / (n * steps):>14.2f}   ({100 * over / sim:.0f}% of simulate)")
        print()
    print(f"speed probe at the start {probe0:.0f} ms, at the end {speed_probe():.0f} ms")
    print(f"other processes' CPU during the timed repetitions: mean {statistics.fmean(FOREIGN):.2f}"
          f", max {max(FOREIGN):.2f} cores (the best repetition is the least disturbed)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
