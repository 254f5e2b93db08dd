"""Benchmark: the recorder's throughput and loss with 10 and 50 agents at 100 Hz, and the log
size per agent-step. Not a test: run it and read the table.

    python bench/bench_recorder.py [--seconds S]

This process stands in for a run: it is the Zenoh peer everyone connects to, answers the
params query with a generated N-agent scenario, and publishes exactly the messages of a run
(per step and agent a SENSE, a BEACON and a COMMAND, then one STATE) paced at 100 Hz of wall
clock, then "done". The recorder (``formation record``) runs as its own process, as it does
under ``formation launch``. The baseline, in the same run, is a plain Zenoh subscriber process
that only counts what it receives: what the transport alone delivers from the same stream.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from agent import protocol  # noqa: E402
from agent.protocol import BeaconMsg, CommandMsg, Keys, Sense, Status, world_state  # noqa: E402
from agent.zenoh_bus import free_port, loopback, make_config  # noqa: E402
from world import scenario  # noqa: E402

COUNTER = r"""
import sys, time, json, zenoh
from agent.zenoh_bus import make_config
conf = make_config("client", connect=[sys.argv[1]])
n = 0
done = False
def cb(s):
    global n, done
    n += 1
    if str(s.key_expr).endswith("/status"):
        done = True
with zenoh.open(conf) as s:
    sub = s.declare_subscriber(sys.argv[2], cb)
    tok = s.liveliness().declare_token(sys.argv[3])
    while not done:
        time.sleep(0.05)
    time.sleep(0.5)
    sub.undeclare()
    tok.undeclare()
print(json.dumps({"received": n}), flush=True)
"""


def make_scenario(n: int, seconds: float) -> scenario.Scenario:
    agents = [{"id": i + 1, "position": [3.0 * i, 0.0]} for i in range(n)]
    edges = [{"from": i, "to": i + 1, "c": [3.0, 0.0]} for i in range(1, n)]
    return scenario.from_dict({
        "scenario": {"name": f"bench{n}", "duration": seconds},
        "controller": {"D": 1.0, "d": 0.5, "M1": 0.9, "M2": 2.0, "epsilon": 29.0},
        "agents": agents, "edges": edges})


def wait_token(session: zenoh.Session, key: str, timeout: float = 30.0) -> None:
    seen = []
    sub = session.liveliness().declare_subscriber(key, lambda s: seen.append(s.kind),
                                                  history=True)
    try:
        deadline = time.monotonic() + timeout
        while zenoh.SampleKind.PUT not in seen:
            if time.monotonic() > deadline:
                sys.exit(f"timed out waiting for {key}")
            time.sleep(0.01)
    finally:
        sub.undeclare()


def stream(n: int, seconds: float, consumer: str) -> dict:
    """Publish one run's messages to a recorder or a counter; return what it saw."""
    sc = make_scenario(n, seconds)
    run = f"bench{n}-{consumer}"
    keys = Keys(run)
    endpoint = loopback(free_port())
    out = Path(tempfile.mkdtemp(prefix="bench-rec-")) / "run.mcap"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    params = protocol.encode_params(dict(sc.resolved), {"mode": "lockstep"})
    with zenoh.open(make_config("peer", listen=[endpoint])) as session:
        q = session.declare_queryable(keys.params, lambda query: query.reply(keys.params,
                                                                                params))
        if consumer == "recorder":
            proc = subprocess.Popen(
                [sys.executable, "-m", "tools", "record", "--run", run, "--connect", endpoint,
                 "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                text=True, env=env, cwd=ROOT, start_new_session=True)
            ready = keys.recorder_ready
        else:
            ready = f"{keys.prefix}/ready/counter"
            proc = subprocess.Popen(
                [sys.executable, "-c", COUNTER, endpoint, keys.everything, ready],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT,
                start_new_session=True)
        try:
            wait_token(session, ready)
            block = zenoh.CongestionControl.BLOCK
            pubs = {}

            def put(key: str, payload: bytes) -> None:
                if key not in pubs:
                    pubs[key] = session.declare_publisher(key, congestion_control=block)
                pubs[key].put(payload)

            sent = 0
            late = 0
            z = [[3.0 * i, 0.0] for i in range(n)]
            zero = [[0.0, 0.0]] * n
            t0 = time.monotonic()
            for k in range(sc.steps):
                t = k * sc.dt
                for i, a in enumerate(sc.ids):
                    put(keys.sense(a), Sense(a, k, t, 0, tuple(z[i]), (0.0, 0.0)).encode())
                    put(keys.beacon(a), BeaconMsg(a, k, k, 0, tuple(z[i]), (0.0, 0.0)).encode())
                    put(keys.cmd(a), CommandMsg(a, k, 0, (0.1, -0.1), (0.1, -0.1), (0.0, 0.0),
                                                False, ()).encode())
                put(keys.state, world_state(k, t, sc.ids, z, zero, zero).encode())
                sent += 3 * n + 1
                wait = t0 + (k + 1) * sc.dt - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                else:
                    late += 1
            put(keys.state, world_state(sc.steps, sc.steps * sc.dt, sc.ids, z, zero,
                                        zero).encode())
            put(keys.status, Status("done", sc.steps, {}).encode())
            sent += 2
            pace = time.monotonic() - t0
            stdout, stderr = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            for p in pubs.values():
                p.undeclare()
            q.undeclare()
    result = next((json.loads(line) for line in reversed(stdout.splitlines())
                   if line.startswith("{")), None)
    if result is None:
        sys.exit(f"{consumer} failed: {stderr.strip()[-500:]}")
    wire = result.get("received")
    if consumer == "recorder":
        from mcap.reader import make_reader

        with open(out, "rb") as f:
            counts = make_reader(f).get_summary().statistics.channel_message_counts
        with open(out, "rb") as f:
            channels = make_reader(f).get_summary().channels
        wire = sum(c for cid, c in counts.items()
                   if channels[cid].topic.startswith("formation/"))
        result["bytes_per_agent_step"] = out.stat().st_size / (n * sc.steps)
        result["bytes"] = out.stat().st_size
        out.unlink()
    result.update(sent=sent, wire_received=wire, pace_s=pace, late_steps=late,
                  steps=sc.steps)
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=10.0, help="sim seconds per case")
    a = ap.parse_args()
    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                if ln.startswith("model name")), platform.processor())
    from importlib.metadata import version

    print(f"python {platform.python_version()}, eclipse-zenoh {version('eclipse-zenoh')}, "
          f"{os.cpu_count()} cores, {cpu}; {a.seconds:g} s of sim time at 100 Hz per case")
    print(f"{'agents':>6} {'consumer':>9} {'msgs/s sent':>11} {'received':>9} {'lost':>6} "
          f"{'late steps':>10} {'bytes/agent-step':>16} {'log MB':>7}")
    for n in (10, 50):
        for consumer in ("counter", "recorder"):
            r = stream(n, a.seconds, consumer)
            lost = r["sent"] - r["wire_received"]
            size = (f"{r['bytes_per_agent_step']:16.1f} {r['bytes'] / 1e6:7.2f}"
                    if "bytes" in r else f"{'-':>16} {'-':>7}")
            print(f"{n:>6} {consumer:>9} {r['sent'] / r['pace_s']:>11.0f} "
                  f"{r['wire_received']:>9} {lost:>6} {r['late_steps']:>10} {size}")


if __name__ == "__main__":
    main()
