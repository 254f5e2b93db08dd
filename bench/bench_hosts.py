"""Agent hosts (issue 20): the runtime with K agents a process, beside its floor, in one run.

Run from the repository root (about 6 minutes on two cores; ``--quick``: about 2):

    python bench/bench_hosts.py [--quick] [--only paper_10,swarm_50]

In one run:

- the graph-scoped floor (bench/message_floor.py: a world and N agent processes exchanging the
  messages of lockstep steps, each agent hearing 2 peers, and nothing else) for N = 10 and 50;
- lockstep launches (``formation launch --json --no-record``) of the paper's ten agents,
  swarm_50 and swarm_100 at one agent a process and packed (``--agents-per-process K``):
  real-time factor, CPU per step of the world and of the agents' processes, resident memory
  per agent process and per agent, threads per process;
- realtime launches at 100 Hz of the ten agents 5 a process and swarm_50 25 a process: the
  share of agent-steps that missed their deadline;
- the issue's targets, each with what was measured.

The machine is shared: each row says the load average (1 min) at its start and the CPU that
other processes used meanwhile (in cores; ``*`` above 0.1); compare rows within one run.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from baselines import measure_floor  # noqa: E402
from launch_run import LAST_SUMMARY, launch_once  # noqa: E402
from machine import quiet_start  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
SCENARIOS = {"paper_10": (CONFIGS / "paper_ten_agents.toml", 10, 10.0),
             "swarm_50": (CONFIGS / "swarm_50.toml", 50, 4.0),
             "swarm_100": (CONFIGS / "swarm_100.toml", 100, 2.0)}
LOCKSTEP = [("paper_10", 1), ("paper_10", 5), ("paper_10", 10), ("swarm_50", 1),
            ("swarm_50", 25), ("swarm_50", 50), ("swarm_100", 50)]
REALTIME = [("paper_10", 5, 60.0), ("swarm_50", 25, 60.0)]
TARGETS = [  # (what, row, key, op, value); key "of_floor": rtf / the graph floor's
    ("ten agents lockstep, one process per agent, of the graph floor", ("paper_10", 1),
     "of_floor", ">=", 0.75),
    ("swarm_50 lockstep, one process per agent, of the graph floor", ("swarm_50", 1),
     "of_floor", ">=", 0.75),
    ("swarm_50 lockstep, 25 agents a process: real-time factor", ("swarm_50", 25), "rtf",
     ">=", 1.5),
    ("swarm_100 lockstep, 50 agents a process: real-time factor", ("swarm_100", 50), "rtf",
     ">=", 0.75),
    ("ten agents realtime 100 Hz, 5 a process: late agent-steps", ("rt paper_10", 5), "late",
     "<=", 0.005),
    ("swarm_50 realtime 100 Hz, 25 a process: late agent-steps", ("rt swarm_50", 25), "late",
     "<=", 0.01),
]


def _f(x, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def lockstep(name: str, k: int, scale: float) -> dict:
    config, n, duration = SCENARIOS[name]
    load = os.getloadavg()[0]
    label = f"{name} K={k}"
    r = launch_once(label, config, [f"scenario.duration={duration * scale}"],
                    dict(os.environ), 900, args=("--agents-per-process", str(k)),
                    processes=-(-n // k))
    return {"name": name, "k": k, "n": n, "load": load, "rtf": r.duration / r.loop_s,
            "ms_step": 1000 * r.loop_s / r.steps, "world": r.cpu_world_ms,
            "agents": r.cpu_agents_ms, "rss": r.rss_max_mb, "rss_agent": r.rss_max_mb * -(-n // k)
            / n, "threads": r.threads, "foreign": r.foreign_share, "threads_cpu": r.per_thread}


def realtime(name: str, k: int, seconds: float) -> dict:
    config, n, _ = SCENARIOS[name]
    load = os.getloadavg()[0]
    label = f"{name} realtime K={k}"
    r = launch_once(label, config, [f"scenario.duration={seconds}"], dict(os.environ), 900,
                    args=("--mode", "realtime", "--agents-per-process", str(k)),
                    processes=-(-n // k))
    rts = LAST_SUMMARY.get(label, {}).get("realtime") or {}
    missed = rts.get("missed_deadline")
    return {"name": f"rt {name}", "k": k, "n": n, "load": load, "steps": r.steps,
            "missed": missed, "late": None if missed is None else missed / (n * r.steps),
            "overruns": rts.get("overruns"), "foreign": r.foreign_share}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs (a third), 15 s realtime")
    ap.add_argument("--only", default=None, metavar="NAME,...",
                    help="only these scenarios (paper_10, swarm_50, swarm_100)")
    ap.add_argument("--no-realtime", action="store_true")
    args = ap.parse_args(argv)
    only = set(args.only.split(",")) if args.only else set(SCENARIOS)
    scale = 0.35 if args.quick else 1.0
    print(quiet_start(30.0) and "")
    print("\nGraph-scoped floors (the messages of lockstep steps alone, each agent hearing 2):")
    print(f"{'N':>4} {'rtf':>7} {'world ms/step':>14} {'agents ms/step':>15} {'load':>6}")
    floors = {}
    for n in (10, 50):
        if not any(SCENARIOS[s][1] == n for s in only):
            continue
        load = os.getloadavg()[0]
        m = measure_floor(n, 300 if args.quick else 600, 1 if args.quick else 2,
                          dict(os.environ), peers=2)
        floors[n] = m if isinstance(m, dict) else {"rtf": float("nan")}
        print(f"{n:>4} {floors[n]['rtf']:>7.2f} {_f(floors[n].get('world_cpu_ms')):>14} "
              f"{_f(floors[n].get('agents_cpu_ms')):>15} {load:>6.1f}", flush=True)
    rows = {}
    print("\nLockstep launches (dt 0.01, no recorder):")
    print(f"{'run':<16} {'rtf':>6} {'of floor':>8} {'ms/step':>8} {'world':>7} {'agents':>7} "
          f"{'RSS/proc':>9} {'RSS/agent':>9} {'threads':>7} {'load':>6} {'other':>6}")
    for name, k in LOCKSTEP:
        if name not in only:
            continue
        r = lockstep(name, k, scale)
        floor = floors.get(r["n"], {}).get("rtf")
        r["of_floor"] = r["rtf"] / floor if floor else None
        rows[(name, k)] = r
        star = "*" if r["foreign"] > 0.1 else " "
        print(f"{name + ' K=' + str(k):<15}{star} {r['rtf']:>6.2f} {_f(r['of_floor']):>8} "
              f"{r['ms_step']:>8.2f} {_f(r['world']):>7} {_f(r['agents']):>7} "
              f"{r['rss']:>9.1f} {r['rss_agent']:>9.1f} {r['threads']:>7} {r['load']:>6.1f} "
              f"{r['foreign']:>6.2f}", flush=True)
    if not args.no_realtime:
        print("\nRealtime launches at 100 Hz:")
        for name, k, seconds in REALTIME:
            if name not in only:
                continue
            r = realtime(name, k, 15.0 if args.quick else seconds)
            rows[(r["name"], k)] = r
            print(f"{name} K={k}: {r['missed']} of {r['n'] * r['steps']} agent-steps late "
                  f"({_f(None if r['late'] is None else 100 * r['late'])} %), "
                  f"{r['overruns']} overruns; load {r['load']:.1f}, other processes "
                  f"{r['foreign']:.2f} cores", flush=True)
    print("\nCPU per step by thread (ms; world, then every agent process together):")
    for key, r in rows.items():
        per = r.get("threads_cpu") or {}
        top = sorted(per.items(), key=lambda kv: -kv[1][0])[:8]
        print(f"  {key[0]} K={key[1]}: " + ", ".join(
            f"{kind}/{name} {v[0]:.2f}" for (kind, name), v in top))
    print("\nTargets:")
    for what, key, field, op, value in TARGETS:
        got = rows.get(key, {}).get(field)
        ok = got is not None and (got >= value if op == ">=" else got <= value)
        print(f"  {what:<66} {op} {value:<6g} measured {_f(got, '.3f')}  "
              f"{'-' if got is None else 'met' if ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
