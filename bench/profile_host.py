"""Where an agent host's Python time goes, function by function (cProfile in every agent's
thread), in a real lockstep run: a world process (``python -m world``) and, in this process,
one host of every agent of the scenario over one Zenoh session (agent/host.py).

    python bench/profile_host.py [--config configs/swarm_50.toml] [--duration 4] [--top 25]

Prints the agents' CPU per agent-step (thread CPU time, from the profile and from
/proc), then the functions with the most own time, per agent-step. cProfile slows Python
down (each call costs more), so the shares, not the absolute figures, are what to read.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "swarm_50.toml"))
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--no-profile", action="store_true", help="thread CPU only")
    ap.add_argument("--world", action="store_true",
                    help="profile the world process's main thread instead of the agents")
    ap.add_argument("--role", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args, rest = ap.parse_known_args(argv)
    if args.role == "world":
        return _world(args.out, rest)

    from agent.discovery import fetch_params
    from agent.host import Host
    from agent.protocol import Keys
    from agent.zenoh_bus import ZenohBus, free_port, loopback, make_config

    endpoint, run = loopback(free_port()), f"prof-{os.getpid()}"
    wprof = f"/tmp/profile-world-{os.getpid()}.prof"
    role = [__file__, "--role", "world", "--out", wprof] if args.world else ["-m", "world"]
    world = subprocess.Popen([sys.executable, *role, args.config, "--run", run,
                              "--listen", endpoint, "--set", f"scenario.duration={args.duration}",
                              "--events", "--json"], stdout=subprocess.PIPE,
                             stderr=subprocess.DEVNULL, text=True, cwd=ROOT)
    profiles: list[cProfile.Profile] = []
    cpu: list[float] = []
    try:
        for line in world.stdout:
            if '"listening"' in line:
                break
        # the rest (progress, the summary) is read away, so the world never blocks on it
        threading.Thread(target=world.stdout.read, daemon=True).start()
        bus = ZenohBus.open(make_config("client", connect=[endpoint]), 30)
        keys = Keys(run)
        params = fetch_params(bus, keys, 30)
        host = Host(bus, keys, params.spec.ids, params.spec, "lockstep", print)
        lock = threading.Lock()
        for node in host.nodes:
            node.run = _measured(node.run, profiles, cpu, lock,
                                 not (args.no_profile or args.world))
        t0 = time.perf_counter()
        status = host.run()
        wall = time.perf_counter() - t0
        bus.close()
        world.wait(60)
    finally:
        if world.poll() is None:
            world.kill()
            world.wait()
    steps = round(args.duration / params.spec.dt)
    n = len(params.spec.ids)
    print(f"{args.config}: {n} agents in one host, {steps} steps, exit {status}; "
          f"{wall:.1f} s from the host's start; load average {os.getloadavg()[0]:.1f}")
    print(f"agents' threads: {1e3 * sum(cpu) / (n * steps):.3f} ms CPU per agent-step "
          f"(start-up included{', under cProfile' if profiles else ''})")
    if args.world:
        stats, n = pstats.Stats(wprof), 1
        os.unlink(wprof)
        print("the world's main thread:")
    elif profiles:
        stats = pstats.Stats(profiles[0])
        for p in profiles[1:]:
            stats.add(p)
    if args.world or profiles:
        rows = sorted(stats.stats.items(), key=lambda kv: -kv[1][2])[:args.top]
        total = sum(v[2] for v in stats.stats.values())
        print(f"\n{'own us/step':>18} {'share':>6} {'calls/step':>17}  function (per "
              f"{'world' if args.world else 'agent'}-step)")
        for (path, line, name), (_, calls, tt, _, _) in rows:
            where = f"{Path(path).name}:{line}" if line else path
            print(f"{1e6 * tt / (n * steps):>18.2f} {100 * tt / total:>5.1f}% "
                  f"{calls / (n * steps):>17.2f}  {name} ({where})")
    return 0


def _world(out: str, argv: list[str]) -> int:
    """The world process, its main thread under cProfile (CPU time), the stats to ``out``."""
    from world.main import main as world_main

    prof = cProfile.Profile(time.thread_time)
    try:
        return prof.runcall(world_main, argv)
    finally:
        prof.dump_stats(out)


def _measured(run, profiles, cpu, lock, profile: bool):
    def wrapped() -> int:
        prof = cProfile.Profile(time.thread_time) if profile else None  # CPU, not waits
        t0 = time.thread_time()
        try:
            if prof is None:
                return run()
            return prof.runcall(run)
        finally:
            with lock:
                cpu.append(time.thread_time() - t0)
                if prof is not None:
                    profiles.append(prof)
    return wrapped


if __name__ == "__main__":
    sys.exit(main())
