"""What authentication and access control cost (issue 11, point 1), measured in one run.

Run from the repository root (a few minutes on two cores; --quick about one):

    python bench/bench_security.py [--quick] [--repeat 3] [--duration 20] [--messages 200000]

1. Lockstep launches of the ten-agent paper scenario, closed (the default: per-run
   credentials, usrpwd on the world's listener, the deny-by-default ACL with exact keys) and
   ``--insecure`` (open), ``--repeat`` launches each, alternated, the fastest loop kept:
   the real-time factor (sim seconds / the stepping loop's wall time, start-up excluded),
   ms per step, and the start-up (every process up and ready).
2. Routing only, as the prototype measured it: a world (Zenoh peer, the configs of
   tools/launch/security.py) routes ``--messages`` BEACON-sized puts from one client to another
   (beacon/0, publisher, congestion control BLOCK); the world's CPU time per routed message
   and the rate, for: open, usrpwd, usrpwd + ACL (exact keys), usrpwd + ACL (wildcards),
   mutual TLS + usrpwd + ACL. The ACL lists are those of an N = 10 run.

Every session is on 127.0.0.1, multicast and gossip scouting off; every process is stopped by
its pid. The machine is shared: the share of the CPUs other processes used is printed, and
only differences larger than the spread between repeats mean anything.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TEN = ROOT / "configs" / "paper_ten_agents.toml"
RUN = "bench"
P = f"formation/{RUN}"
VARIANTS = ("open", "usrpwd", "usrpwd+acl", "usrpwd+acl(*)", "mtls+usrpwd+acl")
TICK = os.sysconf("SC_CLK_TCK")


def busy_seconds() -> float:
    """CPU seconds the whole machine has been busy, from /proc/stat."""
    with open("/proc/stat") as f:
        vals = [int(x) for x in f.readline().split()[1:8]]
    return (sum(vals) - vals[3] - vals[4]) / TICK


def children_seconds() -> float:
    import resource

    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return c.ru_utime + c.ru_stime


def others_share(fn):
    """fn()'s result, and the share of the CPUs that processes other than ours used."""
    b0, c0, t0 = busy_seconds(), children_seconds(), time.monotonic()
    out = fn()
    others = (busy_seconds() - b0) - (children_seconds() - c0)
    return out, max(others, 0.0) / ((time.monotonic() - t0) * (os.cpu_count() or 1))


# --- 1. launches ------------------------------------------------------------------------------


def launch(closed: bool, duration: float) -> dict:
    args = [sys.executable, "-m", "tools", "launch", str(TEN), "--set",
            f"scenario.duration={duration}", "--json", "--no-record"]
    if not closed:
        args.append("--insecure")
    r = subprocess.run(args, capture_output=True, text=True, cwd=ROOT, timeout=1800,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    if r.returncode != 0:
        raise SystemExit(f"launch failed: {r.stderr[-2000:]}")
    s = json.loads(r.stdout)
    assert s["security"].startswith("closed" if closed else "open"), s["security"]
    return {"steps": s["steps"], "wall": s["wall_time"], "start_up": s["start_up"],
            "rtf": s["steps"] * s["dt"] / s["wall_time"]}


def launch_table(repeat: int, duration: float) -> None:
    runs: dict[str, list[dict]] = {"closed": [], "open (--insecure)": []}
    for rep in range(repeat):
        for name in runs:
            out, others = others_share(lambda n=name: launch(n == "closed", duration))
            out["others"] = others
            runs[name].append(out)
            print(f"  launch {rep + 1} {name:18s} rtf {out['rtf']:.2f}, start-up "
                  f"{out['start_up']:.2f} s, others {100 * others:.0f}%", file=sys.stderr,
                  flush=True)
    print(f"\nlockstep launches: paper_ten_agents.toml, {duration:g} s of sim time, "
          f"{repeat} launches each (alternated), the fastest loop kept, {os.cpu_count()} CPUs")
    print("| run | real-time factor | ms per step | start-up (s) | others' CPU share |")
    print("|---|---|---|---|---|")
    best = {}
    for name, rs in runs.items():
        b = max(rs, key=lambda r: r["rtf"])
        best[name] = b
        print(f"| {name} | {b['rtf']:.2f} | {1000 * b['wall'] / b['steps']:.2f} | "
              f"{b['start_up']:.2f} | {100 * b['others']:.0f}% |")
    c, o = best["closed"]["rtf"], best["open (--insecure)"]["rtf"]
    print(f"closed / open real-time factor: {c / o:.3f}")


# --- 2. routing only ----------------------------------------------------------------------------


def variant_configs(name: str, d: Path, n: int = 10) -> tuple[str, str, str]:
    """(world, sender, receiver) config files of one variant; the sender is agent 0, the
    receiver agent 1, which may hear 0."""
    from agent.zenoh_bus import free_port
    from tools.launch.security import secure_configs, write_private

    scheme = "tls" if name.startswith("mtls") else "tcp"
    endpoint = f"{scheme}/127.0.0.1:{free_port()}"
    ids = list(range(n))
    hears = {i: [j for j in ids if j != i] for i in ids}
    wild = "(*)" in name
    sr = secure_configs(RUN, ids, hears, [], d / "s", endpoint=endpoint,
                        hear="all" if wild else "neighbours",
                        key_style="wildcard" if wild else "exact",
                        tls_addresses=["127.0.0.1"] if scheme == "tls" else None)
    if name not in ("open", "usrpwd"):
        return tuple(str(sr.config_files[k]) for k in ("world", "agent-0", "agent-1"))
    world, a0, a1 = sr.world, sr.agents[0], sr.agents[1]
    del world["access_control"]
    if name == "open":
        for c in (world, a0, a1):
            del c["transport"]["auth"]
    return tuple(str(write_private(d / f"{k}.json5", json.dumps(c)))
                 for k, c in (("world", world), ("a0", a0), ("a1", a1)))


def router_main(config_file: str) -> None:
    import zenoh

    session = zenoh.open(zenoh.Config.from_file(config_file))
    try:
        print(json.dumps({"event": "listening"}), flush=True)
        cpu0 = 0.0
        for line in sys.stdin:  # "start", then "stop": the CPU time in between
            if line.strip() == "start":
                cpu0 = time.process_time()
            elif line.strip() == "stop":
                break
        print(json.dumps({"event": "cpu", "cpu": time.process_time() - cpu0}), flush=True)
    finally:
        session.close()


def flood_main(config_file: str, role: str, messages: int) -> None:
    import zenoh
    from zenoh.handlers import FifoChannel

    session = zenoh.open(zenoh.Config.from_file(config_file))
    key = f"{P}/beacon/0"
    try:
        if role == "receiver":
            sub = session.declare_subscriber(key, FifoChannel(1024))
            print(json.dumps({"event": "subscribed"}), flush=True)
            t0 = 0.0
            for n in range(messages):
                sub.recv()
                if n == 0:
                    t0 = time.perf_counter()
            print(json.dumps({"event": "received", "seconds": time.perf_counter() - t0}),
                  flush=True)
            sub.undeclare()
        else:
            pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            matched = threading.Event()
            listener = pub.declare_matching_listener(lambda st: st.matching and matched.set())
            if pub.matching_status.matching:
                matched.set()
            if not matched.wait(30):
                raise SystemExit("sender: no subscriber matched")
            print(json.dumps({"event": "matched"}), flush=True)
            sys.stdin.readline()  # go
            data = bytes(64)  # a BEACON
            for _ in range(messages):
                pub.put(data)
            print(json.dumps({"event": "sent"}), flush=True)
            sys.stdin.readline()  # the receiver has them all: now the session may close
            listener.undeclare()
            pub.undeclare()
    finally:
        session.close()


def run_route(name: str, messages: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-security-") as tmp:
        wf, sf, rf = variant_configs(name, Path(tmp))
        me = [sys.executable, str(Path(__file__).resolve())]

        def start(*args):
            return subprocess.Popen([*me, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    text=True)

        def expect(p, event):
            line = json.loads(p.stdout.readline())
            assert line["event"] == event, line
            return line

        def say(p, text):
            p.stdin.write(text + "\n")
            p.stdin.flush()

        procs = [start("--role", "router", "--config", wf)]
        try:
            expect(procs[0], "listening")
            procs.append(start("--role", "receiver", "--config", rf, "--messages",
                               str(messages)))
            expect(procs[1], "subscribed")
            procs.append(start("--role", "sender", "--config", sf, "--messages", str(messages)))
            expect(procs[2], "matched")
            say(procs[0], "start")
            say(procs[2], "go")
            expect(procs[2], "sent")
            seconds = expect(procs[1], "received")["seconds"]
            say(procs[0], "stop")
            cpu = expect(procs[0], "cpu")["cpu"]
            say(procs[2], "done")
            for p in procs:
                p.wait(30)
            return {"rate": messages / seconds, "world_ns": 1e9 * cpu / messages}
        finally:
            for p in procs:  # by pid, only if something went wrong
                if p.poll() is None:
                    p.kill()
                    p.wait(10)
                for f in (p.stdin, p.stdout):
                    f.close()


def route_table(repeat: int, messages: int) -> None:
    runs: dict[str, list[dict]] = {v: [] for v in VARIANTS}
    for rep in range(repeat):
        for v in VARIANTS:
            out, others = others_share(lambda v=v: run_route(v, messages))
            out["others"] = others
            runs[v].append(out)
            print(f"  route {rep + 1} {v:16s} {out['rate']:8.0f} msg/s, world "
                  f"{out['world_ns']:6.0f} ns CPU/msg, others {100 * others:.0f}%",
                  file=sys.stderr, flush=True)
    med = statistics.median
    print(f"\nrouting only: {messages} beacons agent 0 -> world -> agent 1, {repeat} runs per "
          f"variant, ACL lists of a ten-agent run, {os.cpu_count()} CPUs")
    print("| variant | world CPU per routed message (ns), median (min-max) | messages/s, median "
          "| others' CPU share |")
    print("|---|---|---|---|")
    for v in VARIANTS:
        ns = [r["world_ns"] for r in runs[v]]
        print(f"| {v} | {med(ns):.0f} ({min(ns):.0f}-{max(ns):.0f}) | "
              f"{med(r['rate'] for r in runs[v]):.0f} | "
              f"{100 * med(r['others'] for r in runs[v]):.0f}% |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=["router", "sender", "receiver"], help=argparse.SUPPRESS)
    ap.add_argument("--config", help=argparse.SUPPRESS)
    ap.add_argument("--quick", action="store_true", help="2 launches of 10 s, 50000 messages")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0, help="sim seconds per launch")
    ap.add_argument("--messages", type=int, default=200_000)
    a = ap.parse_args()
    if a.role == "router":
        return router_main(a.config)
    if a.role in ("sender", "receiver"):
        return flood_main(a.config, a.role, a.messages)
    if a.quick:
        a.repeat, a.duration, a.messages = 2, 10.0, 50_000
    launch_table(a.repeat, a.duration)
    route_table(a.repeat, a.messages)


if __name__ == "__main__":
    main()
