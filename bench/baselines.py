"""The baselines each row of the distributed table is set against, measured in the same run:
the reference simulator on the same scenario, the agent's own Python work per step without
Zenoh, and the message floor (bench/message_floor.py: the messages of lockstep steps between
N + 1 processes with nothing else)."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

from machine import wait_quiet


def agent_work(config: Path, overrides: list[str], steps: int = 200) -> float | str:
    """Microseconds of Python work per agent-step in the agent's own code, without Zenoh
    (best of 3): an ``AgentNode`` of the scenario's first agent, on an in-memory bus, is
    handed one sense and N - 1 beacons per step (what its loop takes off its channels) and
    sends its beacon and command. Returns a reason string if the node is not what this
    expects."""
    try:
        from agent.memory_bus import MemoryNetwork
        from agent.node import AgentNode
        from agent.protocol import BeaconMsg, Keys, Sense
        from world import scenario

        sc = scenario.load(config, overrides)
        keys, me = Keys("bench"), sc.ids[0]
        z, v = sc.initial_state()
        zl, vl = z.tolist(), v.tolist()
        script = []
        for k in range(steps):
            beacons = [(keys.beacon(a), BeaconMsg(a, k, k, 0, tuple(zl[i]),
                                                   tuple(vl[i])).encode())
                       for i, a in enumerate(sc.ids) if a != me]
            script.append((Sense(me, k, k * sc.dt, 0, tuple(zl[0]), tuple(vl[0])).encode(),
                           beacons))
        best = float("inf")
        for _ in range(3):  # best of 3, a fresh node each time
            net = MemoryNetwork()
            node = AgentNode(net.bus("agent"), keys, me, sc.run_spec(), "lockstep",
                             lambda line: None)
            node.declare()
            t0 = time.perf_counter()
            for sense, beacons in script:
                node.on_sense(sense)
                for key, payload in beacons:
                    node.on_beacon(key, payload)
            best = min(best, time.perf_counter() - t0)
            sent = sum(1 for _, key, _ in net.sent if key.startswith(keys.cmd("")))
            if sent != steps:
                return f"n/a (the node sent {sent} commands, expected {steps})"
        return 1e6 * best / steps
    except Exception as exc:  # the node's internals changed: say so, do not fail the bench
        return f"n/a ({type(exc).__name__}: {exc})"


def measure_floor(n: int, steps: int, repeat: int, env: dict,
                  peers: int | None = None) -> dict | str:
    """The message pattern alone (bench/message_floor.py), fastest of ``repeat`` runs; with
    ``peers`` = K each agent hears only K others."""
    import message_floor

    runs = []
    for _ in range(max(repeat, 1)):
        wait_quiet(15.0)
        try:
            runs.append(message_floor.measure(n, steps, env=env, peers=peers))
        except (RuntimeError, OSError, ValueError, subprocess.TimeoutExpired) as exc:
            return f"n/a ({exc})"
    best = max(runs, key=lambda m: m["rtf"])
    return {**best, "all_rtf": [m["rtf"] for m in runs]}


def simulate_once(config: Path, overrides: list[str], repeat: int) -> float:
    from world import scenario, simulator

    sc = scenario.load(config, overrides)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        simulator.simulate(sc)
        best = min(best, time.perf_counter() - t0)
    return best

