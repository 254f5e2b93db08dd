"""Lockstep distributed speed for 2 to 50 agent processes, with Zenoh and simulator baselines.

Run from the repository root (about 4 minutes on two cores; --quick about 1):

    python bench/bench_distributed.py [--quick] [--repeat 2] [--env KEY=VALUE ...]

For each scenario it runs ``formation launch CONFIG --json --no-record`` (the world and one
process per agent, lockstep, over Zenoh on 127.0.0.1) and reports:

- steps, the stepping loop's wall time (the summary's "wall_time", start-up excluded),
  steps/s, the real-time factor (sim seconds / loop seconds) and ms per step;
- start-up: the launch's whole wall time minus the loop (so it includes shutting down);
- CPU per step over the loop, world and agents apart, the CPU per delivered message and the
  context switches per step, from /proc/<pid>/stat and /proc/<pid>/task/*/status, read each
  time the launcher's progress line reports a step (the launcher's stderr is a
  pseudo-terminal so that it draws that line), fitted against the step; and the same per
  thread name (python = the interpreter's threads, rx-/tx-/app-/acc- = Zenoh's runtimes);
- memory per agent process: peak resident set (VmRSS sampled every 0.1 s from
  /proc/<pid>/status of the launcher's children while the run goes), mean and max in MB;
- the agent's own Python work per step measured in-process without Zenoh (an AgentNode fed
  the messages of a step), as a share of the agents' measured CPU.

Each scenario is launched ``--repeat`` times and the fastest loop is kept; one extra run of
the ten-agent paper scenario records to MCAP (paper_10r) to show what the recorder costs.

In the same run, for comparison:

- the raw Zenoh round trip between two Python processes on loopback: an echo process (a
  peer listening on tcp/127.0.0.1) and a ping process (a client), express publishers, 64-byte
  payload, p50/p99 over 2000 round trips after a warm-up, and the CPU each side spends per
  round trip (a round trip is one send and one receive in each process);
- a one-way Zenoh stream (client -> listening peer, 64 B, express and not, received through
  a callback and a queue, as the world receives commands): CPU per message at each end under load;
- the reference simulator (``world.simulator.simulate``, one process) on the same scenarios;
- the "floor": the messages of lockstep steps between a world and N agent processes with
  nothing else (bench/message_floor.py), for every N launched: what any implementation of
  this architecture could reach here at most; for N > 7 also with each agent hearing only
  6 others, what sending beacons only to the agents that need them would give.

Scenarios: the paper's two- and ten-agent configs with a shortened duration, and generated
"chain" scenarios of N = 2, 10, 25, 50 agents (a line formation: edges i <-> i+1 with
|c| = 2 m > D, agents on a grid 2.5 m apart, the paper's controller with epsilon = 29),
written as TOML to a temporary directory. The chain rows compare like with like across N.

The machine is shared: before each launch the script waits (up to 15 s) for other processes
to leave the CPUs idle, measures how much CPU they used during the launch (/proc/stat minus
our own processes) and flags rows where they used more than 0.1 cores.

Every Zenoh session here disables multicast scouting and uses tcp/127.0.0.1 endpoints only
(agent.bus.make_config). Every process started is stopped by its pid.

Where each part lives: zenoh_baseline.py (the round trip and the stream, each end a process
of its own), launch_run.py (one launch watched from outside, with procwatch.py reading
/proc), baselines.py (the simulator, the agent's own work, the floor), chain.py (the
generated scenarios) and distributed_table.py (what is printed).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

from baselines import agent_work, measure_floor, simulate_once
from chain import chain_toml
from distributed_table import FLOOR_PEERS, print_details, print_floors, print_table
from launch_run import LEFTOVERS, RunResult, launch_once
from machine import cpu_model, git_state, quiet_start, speed_probe, wait_quiet
from zenoh_baseline import print_baselines

ROOT = Path(__file__).resolve().parents[1]
PAPER = {2: ROOT / "configs/paper_two_agents.toml", 10: ROOT / "configs/paper_ten_agents.toml"}


def parse_durations(text: str) -> dict[int, float]:
    out = {}
    for part in text.split(","):
        n, _, s = part.partition("=")
        out[int(n)] = float(s)
    return out


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="only N = 2 and 10 (the paper configs), short durations")
    ap.add_argument("--durations", default="2=10,10=10,25=4,50=2", metavar="N=S,...",
                    help="simulated seconds per N (default %(default)s)")
    ap.add_argument("--no-recorder-row", dest="recorder_row", action="store_false",
                    help="skip the extra paper_10 run with the MCAP recorder on")
    ap.add_argument("--no-chain", action="store_true",
                    help="skip the generated chain scenarios for N = 2 and 10")
    ap.add_argument("--only", default=None, metavar="N,...", help="run only these N")
    ap.add_argument("--rtt-count", type=int, default=2000)
    ap.add_argument("--tput-count", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=2,
                    help="launches per scenario; the fastest loop is reported (default 2)")
    ap.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                    help="extra environment for the launch (the launcher passes it on to the "
                    "world and agents), e.g. ZENOH_RUNTIME=...")
    ap.add_argument("--timeout", type=float, default=600.0, help="per launch [s]")
    ap.add_argument("--wait-quiet", type=float, default=120.0, metavar="S",
                    help="wait up to S seconds for other processes to leave the CPUs idle "
                    "before starting (default %(default)s)")
    args = ap.parse_args(argv)
    args.env_extra = {}
    for kv in args.env:
        k, sep, v = kv.partition("=")
        if not sep:
            ap.error(f"--env {kv}: expected KEY=VALUE")
        args.env_extra[k] = v
    args.durations = parse_durations(args.durations)
    if args.quick:
        args.durations = {2: 3.0, 10: 3.0}
        args.no_chain = True
        args.recorder_row = False
        args.rtt_count = min(args.rtt_count, 1000)
        args.tput_count = min(args.tput_count, 5000)
    args.only = {int(x) for x in args.only.split(",")} if args.only else None
    return args


def plan_runs(args: argparse.Namespace, tmp: Path) -> list[tuple[str, Path, list[str], bool]]:
    """(label, scenario file, --set overrides, record) of every scenario to launch."""
    plan: list[tuple[str, Path, list[str], bool]] = []
    for n, dur in sorted(args.durations.items()):
        if args.only and n not in args.only:
            continue
        over = [f"scenario.duration={dur:g}"]
        if n in PAPER:
            plan.append((f"paper_{n}", PAPER[n], over, False))
            if n == 10 and args.recorder_row:
                plan.append(("paper_10r", PAPER[n], over, True))
        if n not in PAPER or not args.no_chain:
            path = tmp / f"chain{n}.toml"
            path.write_text(chain_toml(n, dur))
            plan.append((f"chain{n}", path, [], False))
    return plan


def fastest_launch(args: argparse.Namespace, label: str, path: Path, over: list[str],
                   record: Path | None, env: dict, problems: list[str]) -> RunResult | None:
    """The fastest of ``--repeat`` launches of one scenario (None: every one failed)."""
    best = None
    for rep in range(args.repeat):
        waited, share = wait_quiet(min(15.0, args.wait_quiet))
        probe = speed_probe()
        print(f"running {label} #{rep + 1} (waited {waited:.0f} s for quiet CPUs, "
              f"other load {100 * share:.0f}%, probe {probe:.0f} ms) ...",
              file=sys.stderr, flush=True)
        try:
            r = launch_once(label, path, over, env, args.timeout, record=record)
        except RuntimeError as exc:
            problems.append(str(exc))
            print(f"  FAILED: {exc}", file=sys.stderr, flush=True)
            continue
        r.probe_ms = probe
        r.tries = rep + 1
        print(f"  {1000 * r.loop_s / r.steps:.2f} ms/step, other processes "
              f"{r.foreign_share:.2f} cores", file=sys.stderr, flush=True)
        if best is None or r.loop_s < best.loop_s:
            best = r
    if best is not None:
        best.tries = args.repeat
    return best


def main(argv: list[str] | None = None) -> int:
    import numpy as np

    args = parse_args(argv)
    env = {**os.environ, "PYTHONUNBUFFERED": "1", **args.env_extra}
    print(f"Python {platform.python_version()}, numpy {np.__version__}, eclipse-zenoh "
          f"{metadata.version('eclipse-zenoh')}")
    print(f"CPU: {cpu_model()}, {os.cpu_count()} logical cores; "
          f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')}; formation-lab {git_state()}")
    probe0 = quiet_start(args.wait_quiet)
    if args.env:
        print("extra environment: " + " ".join(args.env))
    print()
    print_baselines(args.repeat, args.rtt_count, args.tput_count, env)
    print(flush=True)

    results: list[tuple[RunResult, float]] = []
    floors: dict[int, dict | str] = {}
    floors_few: dict[int, dict | str] = {}
    problems: list[str] = []
    with tempfile.TemporaryDirectory(prefix="bench-distributed-") as tmp:
        for label, path, over, record in plan_runs(args, Path(tmp)):
            log = Path(tmp) / f"{label}.mcap" if record else None
            best = fastest_launch(args, label, path, over, log, env, problems)
            if best is None:
                continue
            if best.n not in floors:
                floors[best.n] = measure_floor(best.n, best.steps, args.repeat, env)
                if best.n > FLOOR_PEERS + 1:  # what beacons to nearby agents only would give
                    floors_few[best.n] = measure_floor(best.n, best.steps, 1, env,
                                                       peers=FLOOR_PEERS)
            sim = simulate_once(path, over, repeat=3)
            best.agent_work_us = agent_work(path, over)
            results.append((best, sim))

    print_table(results, floors, args.repeat)
    print()
    print_details(results)
    print_floors(floors, floors_few)
    print(f"speed probe at the start {probe0:.0f} ms, at the end {speed_probe():.0f} ms")
    problems += LEFTOVERS
    if problems:
        print()
        print("PROBLEMS:")
        for p in problems:
            print("  " + p)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
