"""The raw Zenoh baselines the distributed benches compare with, measured in the same run: the
round trip between two Python processes on loopback and a one-way stream's CPU per message.

Each end is a process of its own running this file with ``--role``:

    python bench/zenoh_baseline.py --role echo --endpoint tcp/127.0.0.1:PORT

Every Zenoh session here disables multicast scouting and uses a tcp/127.0.0.1 endpoint
(agent.zenoh_bus.make_config); every process started is stopped by its pid.
"""

from __future__ import annotations

import argparse
import json
import queue
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

from procwatch import stop_pid

PAYLOAD = 64


def role_echo(endpoint: str) -> int:
    """A listening peer that sends every ping back; "S" makes it report its CPU and exit."""
    import zenoh

    from agent.zenoh_bus import make_config

    session = zenoh.open(make_config("peer", listen=[endpoint]))
    pub = session.declare_publisher("bench/rtt/pong", express=True)
    state = {"t0": time.process_time(), "n": 0}
    done = threading.Event()

    def on_ping(sample) -> None:
        data = sample.payload.to_bytes()
        tag = data[:1]
        if tag == b"M":  # start of the timed part: reset the counters
            state["t0"], state["n"] = time.process_time(), 0
        elif tag == b"S":
            info = {"cpu": time.process_time() - state["t0"], "n": state["n"]}
            pub.put(json.dumps(info).encode())
            done.set()
            return
        state["n"] += 1
        pub.put(data)

    sub = session.declare_subscriber("bench/rtt/ping", on_ping)
    print("ready", flush=True)
    try:
        done.wait(timeout=300)
        time.sleep(0.2)  # let the last reply leave before the session closes
    finally:
        sub.undeclare()
        pub.undeclare()
        session.close()
    return 0


def role_ping(endpoint: str, count: int, warmup: int) -> int:
    """A client that pings the echo ``count`` times and prints the statistics as JSON."""
    import zenoh

    from agent.zenoh_bus import make_config

    session = zenoh.open(make_config("client", connect=[endpoint]))
    replies: queue.SimpleQueue = queue.SimpleQueue()
    sub = session.declare_subscriber("bench/rtt/pong",
                                     lambda s: replies.put(s.payload.to_bytes()))
    pub = session.declare_publisher("bench/rtt/ping", express=True)
    payload = b"P" * PAYLOAD
    try:
        deadline = time.monotonic() + 30
        while True:  # until the echo's subscription has reached us and back
            pub.put(payload)
            try:
                replies.get(timeout=0.2)
                break
            except queue.Empty:
                if time.monotonic() > deadline:
                    raise RuntimeError("no echo within 30 s") from None
        time.sleep(0.3)
        while not replies.empty():
            replies.get()
        for _ in range(warmup):
            pub.put(payload)
            replies.get(timeout=5)
        pub.put(b"M" + payload[1:])
        replies.get(timeout=5)
        rtts = []
        cpu0 = time.process_time()
        for _ in range(count):
            t0 = time.perf_counter_ns()
            pub.put(payload)
            replies.get(timeout=5)
            rtts.append(time.perf_counter_ns() - t0)
        cpu = time.process_time() - cpu0
        pub.put(b"S")
        echo = json.loads(replies.get(timeout=5))
    finally:
        sub.undeclare()
        pub.undeclare()
        session.close()
    rtts.sort()
    us = [r / 1000 for r in rtts]
    print(json.dumps({
        "count": count, "p50_us": us[len(us) // 2], "p99_us": us[int(len(us) * 0.99)],
        "mean_us": statistics.fmean(us), "min_us": us[0],
        "client_cpu_us_per_rt": 1e6 * cpu / count,
        "echo_cpu_us_per_rt": 1e6 * echo["cpu"] / max(echo["n"], 1)}))
    return 0


def role_sink(endpoint: str, count: int) -> int:
    """A listening peer that receives ``count`` messages through a callback and a queue (as
    the world receives commands) and prints the CPU per message it spent receiving them."""
    import zenoh

    from agent.zenoh_bus import make_config

    session = zenoh.open(make_config("peer", listen=[endpoint]))
    inbox: queue.Queue = queue.Queue()
    sub = session.declare_subscriber("bench/tput", lambda s: inbox.put(s.payload.to_bytes()))
    print("ready", flush=True)
    try:
        inbox.get(timeout=60)
        cpu0, t0 = time.process_time(), time.perf_counter()
        for _ in range(count - 1):
            inbox.get(timeout=60)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - t0
    finally:
        sub.undeclare()
        session.close()
    print(json.dumps({"cpu_us": 1e6 * cpu / (count - 1), "wall_us": 1e6 * wall / (count - 1)}))
    return 0


def role_source(endpoint: str, count: int, express: bool) -> int:
    """A client that publishes ``count`` 64-byte messages as fast as it can (BLOCK)."""
    import zenoh
    from zenoh import CongestionControl

    from agent.zenoh_bus import make_config

    session = zenoh.open(make_config("client", connect=[endpoint]))
    pub = session.declare_publisher("bench/tput", express=express,
                                    congestion_control=CongestionControl.BLOCK)
    payload = b"T" * PAYLOAD
    try:
        time.sleep(1.0)  # let the subscription reach us
        cpu0, t0 = time.process_time(), time.perf_counter()
        for _ in range(count):
            pub.put(payload)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - t0
        time.sleep(0.5)
    finally:
        pub.undeclare()
        session.close()
    print(json.dumps({"cpu_us": 1e6 * cpu / count, "wall_us": 1e6 * wall / count}))
    return 0


def measure_throughput(count: int, express: bool, env: dict) -> dict:
    from agent.zenoh_bus import free_port, loopback

    endpoint = loopback(free_port())
    me = [sys.executable, str(Path(__file__).resolve())]
    sink = subprocess.Popen([*me, "--role", "sink", "--endpoint", endpoint, "--count",
                             str(count)], stdout=subprocess.PIPE, text=True,
                            start_new_session=True, env=env)
    source = None
    try:
        if sink.stdout.readline().strip() != "ready":
            raise RuntimeError("sink process did not start")
        source = subprocess.Popen([*me, "--role", "source", "--endpoint", endpoint, "--count",
                                   str(count)] + (["--express"] if express else []),
                                  stdout=subprocess.PIPE, text=True, start_new_session=True,
                                  env=env)
        out_src, _ = source.communicate(timeout=120)
        out_sink, _ = sink.communicate(timeout=120)
        return {"source": json.loads(out_src.strip().splitlines()[-1]),
                "sink": json.loads(out_sink.strip().splitlines()[-1])}
    finally:
        for p in (source, sink):
            if p is not None:
                stop_pid(p)


def measure_rtt(count: int, warmup: int, env: dict) -> dict:
    from agent.zenoh_bus import free_port, loopback

    endpoint = loopback(free_port())
    me = [sys.executable, str(Path(__file__).resolve())]
    echo = subprocess.Popen([*me, "--role", "echo", "--endpoint", endpoint],
                            stdout=subprocess.PIPE, text=True, start_new_session=True, env=env)
    ping = None
    try:
        line = echo.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError(f"echo process did not start (it printed {line!r})")
        ping = subprocess.Popen([*me, "--role", "ping", "--endpoint", endpoint,
                                 "--count", str(count), "--warmup", str(warmup)],
                                stdout=subprocess.PIPE, text=True, start_new_session=True,
                                env=env)
        out, _ = ping.communicate(timeout=120)
        if ping.returncode != 0:
            raise RuntimeError(f"ping process exited with status {ping.returncode}")
        echo.wait(timeout=10)
        return json.loads(out.strip().splitlines()[-1])
    finally:
        for p in (ping, echo):
            if p is not None:
                stop_pid(p)


def print_baselines(repeat: int, rtt_count: int, tput_count: int, env: dict) -> None:
    """Measure and print the round trip (best p50 of ``repeat``) and the one-way stream."""
    rtts = [measure_rtt(rtt_count, 200, env) for _ in range(max(repeat, 1))]
    rtt = min(rtts, key=lambda x: x["p50_us"])
    print(f"Zenoh round trip, 2 Python processes on loopback (echo = listening peer, ping = "
          f"client), express, {PAYLOAD} B, {rtt['count']} round trips (best p50 of "
          f"{len(rtts)} measurements: " + ", ".join(f"{x['p50_us']:.0f}" for x in rtts)
          + " us):")
    print(f"  p50 {rtt['p50_us']:.0f} us, p99 {rtt['p99_us']:.0f} us, mean "
          f"{rtt['mean_us']:.0f} us, min {rtt['min_us']:.0f} us; CPU per round trip: client "
          f"{rtt['client_cpu_us_per_rt']:.0f} us, echo {rtt['echo_cpu_us_per_rt']:.0f} us")
    tput = {e: measure_throughput(tput_count, e, env) for e in (True, False)}
    print(f"Zenoh one-way stream, client -> listening peer, {tput_count} messages of "
          f"{PAYLOAD} B as fast as BLOCK allows, received through a callback and a queue:")
    for e, t in tput.items():
        print(f"  {'express    ' if e else 'not express'}: sender {t['source']['cpu_us']:.1f} "
              f"us CPU per message, receiver {t['sink']['cpu_us']:.1f} us CPU per message, "
              f"{t['sink']['wall_us']:.1f} us per message")


def main(argv: list[str] | None = None) -> int:
    """One end of a measurement, in a process of its own."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=("echo", "ping", "sink", "source"), required=True)
    ap.add_argument("--express", action="store_true")
    ap.add_argument("--endpoint", required=True)
    ap.add_argument("--count", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=200)
    args = ap.parse_args(argv)
    if args.role == "echo":
        return role_echo(args.endpoint)
    if args.role == "ping":
        return role_ping(args.endpoint, args.count, args.warmup)
    if args.role == "sink":
        return role_sink(args.endpoint, args.count)
    return role_source(args.endpoint, args.count, args.express)


if __name__ == "__main__":
    sys.exit(main())
