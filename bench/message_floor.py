"""The message pattern of a lockstep run and nothing else: how fast can it go on this machine?

A world process and N agent processes exchange exactly the messages of lockstep steps:

- the world sends each agent its sense (express, as the world does);
- each agent, once its sense is in, publishes its beacon (not express, not delivered back to
  itself, as the agents do), which reaches the N - 1 others through the world's session;
- each agent, once every peer's beacon of the step is in, sends its command (express);
- the world starts the next step once every command is in.

The payloads have the sizes of the protocol's messages (agent/protocol.py) and every
publisher uses BLOCK, as in a run. Nothing else happens: no control law, no latency model, no
decoding beyond the step number, no trajectory, no progress reports, no recorder. Every
receive reads a Zenoh FIFO channel in the process's main thread, the cheapest way of receiving
that we found (docs/performance.md). So the speed this reaches bounds what an implementation
of the architecture (one Python process per agent, all-to-all beacons each step over Zenoh
on loopback) can reach here, whatever its own code costs: bench_distributed.py prints it
beside every launch as the "floor".

    python bench/message_floor.py [--n 10] [--steps 1000] [--warmup 100]

Every session disables multicast scouting and uses tcp/127.0.0.1 (agent.bus.make_config);
every process started is stopped by its pid.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

STEP = struct.Struct("<q")
PREFIX = "benchfloor"


def payload_sizes() -> dict[str, int]:
    """Sizes of a sense, a beacon and a command (no active repulsions) on the wire."""
    from agent.protocol import BeaconMsg, CommandMsg, Sense

    z = (1.0, 2.0)
    return {"sense": len(Sense(1, 5, 0.05, 0, z, z).encode()),
            "beacon": len(BeaconMsg(1, 5, 5, 0, z, z).encode()),
            "cmd": len(CommandMsg(1, 5, 0, z, z, z, False, ()).encode())}


def _payload(step: int, size: int) -> bytes:
    return STEP.pack(step) + bytes(max(size - STEP.size, 0))


def _step_of(sample) -> int:
    return STEP.unpack_from(sample.payload.to_bytes())[0]


def role_world(endpoint: str, n: int, steps: int, warmup: int) -> int:
    import zenoh
    from zenoh import CongestionControl
    from zenoh.handlers import FifoChannel

    from agent.zenoh_bus import make_config

    size = payload_sizes()
    session = zenoh.open(make_config("peer", listen=[endpoint]))
    try:
        senses = [session.declare_publisher(f"{PREFIX}/sense/{i}", express=True,
                                            congestion_control=CongestionControl.BLOCK)
                  for i in range(n)]
        cmds = session.declare_subscriber(f"{PREFIX}/cmd/*", FifoChannel(4096))
        ready = session.liveliness().declare_subscriber(f"{PREFIX}/ready/*", FifoChannel(256),
                                                        history=True)
        print("listening", flush=True)
        seen: set[str] = set()
        while len(seen) < n:
            seen.add(str(ready.recv().key_expr))
        t0 = cpu0 = 0.0
        for k in range(warmup + steps):
            if k == warmup:
                t0, cpu0 = time.perf_counter(), time.process_time()
            data = _payload(k, size["sense"])
            for pub in senses:
                pub.put(data)
            for _ in range(n):
                if _step_of(cmds.recv()) != k:
                    raise RuntimeError(f"a command of another step arrived at step {k}")
        wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
        print(json.dumps({"wall_s": wall, "world_cpu_s": cpu}), flush=True)
        time.sleep(0.3)  # let the last messages leave before the session goes
    finally:
        session.close()
    return 0


def heard_by(me: int, n: int, peers: int | None) -> list[int]:
    """Whose beacons agent ``me`` waits for: everyone else, or with ``peers`` = K only K
    others (the next ids, wrapping), as if beacons reached only the agents that need them."""
    if peers is None or peers >= n - 1:
        return [j for j in range(n) if j != me]
    return [(me + d) % n for d in range(1, peers + 1)]


def role_agent(endpoint: str, me: int, n: int, steps: int, warmup: int,
               peers: int | None = None) -> int:
    import zenoh
    from zenoh import CongestionControl, Locality
    from zenoh.handlers import FifoChannel

    from agent.zenoh_bus import make_config

    size = payload_sizes()
    session = zenoh.open(make_config("client", connect=[endpoint]))
    try:
        sense = session.declare_subscriber(f"{PREFIX}/sense/{me}", FifoChannel(4096))
        sources = heard_by(me, n, peers)
        if len(sources) == n - 1:  # one subscription for all, as the agents have
            channels = [session.declare_subscriber(f"{PREFIX}/beacon/*", FifoChannel(4096))]
        else:
            channels = [session.declare_subscriber(f"{PREFIX}/beacon/{j}", FifoChannel(4096))
                        for j in sources]
        per_channel = len(sources) // len(channels)
        hellos = session.declare_subscriber(f"{PREFIX}/hello/*", FifoChannel(4096))
        beacon_pub = session.declare_publisher(f"{PREFIX}/beacon/{me}", express=False,
                                               congestion_control=CongestionControl.BLOCK,
                                               allowed_destination=Locality.REMOTE)
        cmd_pub = session.declare_publisher(f"{PREFIX}/cmd/{me}", express=True,
                                            congestion_control=CongestionControl.BLOCK)
        hello_pub = session.declare_publisher(f"{PREFIX}/hello/{me}",
                                              allowed_destination=Locality.REMOTE)
        # As in a run: hellos until every peer has been heard (so every route exists), then
        # a ready token; hellos go on until the first step, for peers that are later.
        heard: set[str] = set()
        token = None
        first = None
        while first is None:
            hello_pub.put(b"hello")
            time.sleep(0.02)
            while (s := hellos.try_recv()) is not None:
                heard.add(str(s.key_expr))
            if token is None and len(heard) >= n - 1:  # every route exists
                token = session.liveliness().declare_token(f"{PREFIX}/ready/{me}")
            first = sense.try_recv()
        # A full channel would stall Zenoh's receiving thread, and late peers still say hello.
        hellos.undeclare()
        early: dict[int, int] = {}
        cpu0 = time.process_time()
        sample = first
        for k in range(warmup + steps):
            if k == warmup:
                cpu0 = time.process_time()
            if sample is None:
                sample = sense.recv()
            if _step_of(sample) != k:
                raise RuntimeError(f"agent {me}: sense of another step at step {k}")
            sample = None
            beacon_pub.put(_payload(k, size["beacon"]))
            for ch in channels:
                key = (id(ch), k)
                while early.get(key, 0) < per_channel:
                    s = _step_of(ch.recv())
                    early[(id(ch), s)] = early.get((id(ch), s), 0) + 1
                del early[key]
            cmd_pub.put(_payload(k, size["cmd"]))
        print(json.dumps({"agent_cpu_s": time.process_time() - cpu0}), flush=True)
        time.sleep(0.3)
    finally:
        session.close()
    return 0


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
    if p.stdout is not None:
        p.stdout.close()


def measure(n: int, steps: int, warmup: int = 100, env: dict | None = None,
            timeout: float = 300.0, peers: int | None = None) -> dict:
    """Run the pattern once. Returns wall_s, steps, rtf (dt = 0.01 s), world and agents' CPU
    per step in ms."""
    from agent.zenoh_bus import free_port, loopback

    endpoint = loopback(free_port())
    me = [sys.executable, str(Path(__file__).resolve())]
    common = ["--endpoint", endpoint, "--n", str(n), "--steps", str(steps),
              "--warmup", str(warmup)] + ([] if peers is None else ["--peers", str(peers)])
    env = env or {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs: list[subprocess.Popen] = []
    try:
        world = subprocess.Popen([*me, "--role", "world", *common], stdout=subprocess.PIPE,
                                 text=True, start_new_session=True, env=env)
        procs.append(world)
        if world.stdout.readline().strip() != "listening":
            raise RuntimeError("the floor's world process did not start")
        agents = [subprocess.Popen([*me, "--role", "agent", "--id", str(i), *common],
                                   stdout=subprocess.PIPE, text=True, start_new_session=True,
                                   env=env) for i in range(n)]
        procs += agents
        deadline = time.monotonic() + timeout
        out = json.loads(world.stdout.readline() or "{}")
        if "wall_s" not in out:
            raise RuntimeError("the floor's world process ended without a result")
        agent_cpu = 0.0
        for a in agents:
            line = a.stdout.readline()
            if not line:
                raise RuntimeError("a floor agent process ended without a result")
            agent_cpu += json.loads(line)["agent_cpu_s"]
        for p in procs:
            p.wait(max(deadline - time.monotonic(), 1.0))
    finally:
        for p in procs:
            _stop(p)
    return {"n": n, "steps": steps, "peers": len(heard_by(0, n, peers)),
            "wall_s": out["wall_s"],
            "rtf": steps * 0.01 / out["wall_s"],
            "world_cpu_ms": 1000 * out["world_cpu_s"] / steps,
            "agents_cpu_ms": 1000 * agent_cpu / steps}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--peers", type=int, default=None, metavar="K",
                    help="each agent hears only K others (default: all N - 1)")
    ap.add_argument("--role", choices=("world", "agent"), help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    ap.add_argument("--id", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    # SIGTERM (a timeout, a supervisor) unwinds like Ctrl-C, so the children are stopped.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    if args.role == "world":
        return role_world(args.endpoint, args.n, args.steps, args.warmup)
    if args.role == "agent":
        return role_agent(args.endpoint, args.id, args.n, args.steps, args.warmup, args.peers)
    heard = len(heard_by(0, args.n, args.peers))
    print(f"message pattern of a lockstep step, N = {args.n}, each agent hears {heard} "
          f"others, payloads {payload_sizes()} B")
    print(f"{'run':>3} {'steps/s':>8} {'RTF':>6} {'world CPU ms/step':>18} "
          f"{'agents CPU ms/step':>19}")
    for r in range(args.repeat):
        m = measure(args.n, args.steps, args.warmup, peers=args.peers)
        print(f"{r + 1:>3} {m['steps'] / m['wall_s']:>8.0f} {m['rtf']:>6.2f} "
              f"{m['world_cpu_ms']:>18.2f} {m['agents_cpu_ms']:>19.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
