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
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import pty
import queue
import re
import resource
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

from machine import (  # noqa: E402
    busy_seconds,
    cpu_model,
    git_state,
    own_seconds,
    quiet_start,
    speed_probe,
    wait_quiet,
)

ROOT = Path(__file__).resolve().parents[1]
FLOOR_PEERS = 6  # the floor is also measured with each agent hearing only this many others
TICK = os.sysconf("SC_CLK_TCK")
PAGE_MB = 1.0 / 1024  # VmRSS is in kB
PAYLOAD = 64
LEFTOVERS: list[str] = []  # processes a launcher left running (killed by pid, reported)

# --------------------------------------------------------------------------------------------
# The Zenoh round trip: two roles of this same script, each in a process of its own.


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


def stop_pid(p: subprocess.Popen, sig: int = signal.SIGTERM, grace: float = 5.0) -> None:
    if p.poll() is not None:
        return
    try:
        os.kill(p.pid, sig)
        p.wait(timeout=grace)
    except ProcessLookupError:
        return
    except subprocess.TimeoutExpired:
        os.kill(p.pid, signal.SIGKILL)
        p.wait()


# --------------------------------------------------------------------------------------------
# Generated scenarios.


def chain_toml(n: int, duration: float) -> str:
    """n agents on a grid 2.5 m apart; the formation is a line, edges i <-> i+1, |c| = 2 m."""
    cols = math.ceil(math.sqrt(n))
    lines = [
        "# Generated by bench/bench_distributed.py: a chain (line) formation.",
        "[scenario]", f'name = "chain{n}"', 'method = "rvf"', "dt = 0.01",
        f"duration = {duration}", "seed = 0", "",
        "[controller]", "D = 1.0", "d = 0.5", "M1 = 0.9", "M2 = 2.0", "eta = 1.0",
        "epsilon = 29.0", "a_max = 2.0", "a_max_enabled = true", "",
    ]
    for k in range(n):
        row, col = divmod(k, cols)
        lines += ["[[agents]]", f"id = {k + 1}", f"position = [{2.5 * col}, {2.5 * row}]", ""]
    for k in range(1, n):
        lines += ["[[edges]]", f"from = {k}", f"to = {k + 1}", "c = [2.0, 0.0]", ""]
        lines += ["[[edges]]", f"from = {k + 1}", f"to = {k}", "c = [-2.0, 0.0]", ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Watching a launch: its children's memory and CPU from /proc.


def children_of(pid: int) -> list[int]:
    out: list[int] = []
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            try:
                out += [int(x) for x in (task / "children").read_text().split()]
            except OSError:
                pass
    except OSError:
        pass
    return out


def read_status(pid: int, keys: tuple[str, ...] = ("VmRSS", "VmHWM", "Threads")
                ) -> dict[str, int]:
    got = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            key, _, val = line.partition(":")
            if key in keys:
                got[key] = int(val.split()[0])
    except OSError:
        pass
    return got


def read_ticks(pid: int) -> int | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(fields[11]) + int(fields[12])  # utime + stime


def read_switches(pid: int) -> int:
    """Context switches (voluntary and not) of every thread of ``pid`` so far."""
    total = 0
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return 0
    for task in tasks:
        try:
            for line in (task / "status").read_text().splitlines():
                if line.startswith(("voluntary_ctxt_switches", "nonvoluntary_ctxt_switches")):
                    total += int(line.split()[1])
        except OSError:
            pass
    return total


def read_threads(pid: int) -> dict[str, tuple[int, int, int]]:
    """Per thread name (digits dropped: rx-0, rx-1 -> rx-): (CPU ticks, kernel ticks,
    context switches) of every thread of ``pid`` so far."""
    out: dict[str, tuple[int, int, int]] = {}
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return out
    for task in tasks:
        try:
            name = re.sub(r"\d+$", "", (task / "comm").read_text().strip())
            f = (task / "stat").read_text().rsplit(")", 1)[1].split()
            sw = sum(int(x) for x in re.findall(r"ctxt_switches:\s+(\d+)",
                                                (task / "status").read_text()))
        except OSError:
            continue
        t, k, c = out.get(name, (0, 0, 0))
        out[name] = (t + int(f[11]) + int(f[12]), k + int(f[12]), c + sw)
    return out


def cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    except OSError:
        return []


@dataclass
class Proc:
    pid: int
    kind: str  # "world" or "agent"
    args: list[str] = field(default_factory=list)
    peak_rss_kb: int = 0
    hwm_kb: int = 0
    threads: int = 0


@dataclass
class Watch:
    """Samples the launcher's children; snapshots their CPU when the launcher reports a step."""

    launcher: int
    procs: dict[int, Proc] = field(default_factory=dict)
    marks: list[tuple[int, dict[str, int]]] = field(default_factory=list)
    # (step, {(kind, thread name): (ticks, kernel ticks, switches)}), every 2 s or so
    thread_marks: list[tuple[int, dict]] = field(default_factory=list)
    last_thread_mark: float = 0.0
    lock: threading.Lock = field(default_factory=threading.Lock)
    stop: threading.Event = field(default_factory=threading.Event)

    def discover(self) -> None:
        for c in children_of(self.launcher):
            if c in self.procs:
                continue
            args = cmdline(c)
            if args[1:3] in (["-m", "world"], ["-m", "agent"]):
                self.procs[c] = Proc(c, args[2], args)
            elif args[1:4] == ["-m", "tools", "record"]:
                self.procs[c] = Proc(c, "recorder", args)

    def sample(self) -> None:
        with self.lock:
            self.discover()
            for p in self.procs.values():
                st = read_status(p.pid)
                if st:
                    p.peak_rss_kb = max(p.peak_rss_kb, st.get("VmRSS", 0))
                    p.hwm_kb = max(p.hwm_kb, st.get("VmHWM", 0))
                    p.threads = max(p.threads, st.get("Threads", 0))

    def mark(self, step: int) -> None:
        """CPU ticks of the launcher, the world and all agents, now, with the step the
        launcher just reported (kept only if every process is still there)."""
        with self.lock:
            self.discover()
            ticks = {"world": 0, "agent": 0, "recorder": 0, "switches": 0,
                     "launcher": read_ticks(self.launcher) or 0}
            for p in self.procs.values():
                t = read_ticks(p.pid)
                if t is None:
                    return  # shutting down
                ticks[p.kind] += t
                ticks["switches"] += read_switches(p.pid)
            self.marks.append((step, ticks))
            now = time.monotonic()
            if now - self.last_thread_mark >= 2.0:
                self.last_thread_mark = now
                per: dict[tuple[str, str], tuple[int, int, int]] = {}
                for p in self.procs.values():
                    for name, v in read_threads(p.pid).items():
                        old = per.get((p.kind, name), (0, 0, 0))
                        per[(p.kind, name)] = tuple(a + b for a, b in zip(old, v, strict=True))
                self.thread_marks.append((step, per))

    def run(self) -> None:
        while not self.stop.wait(0.1):
            self.sample()


# the launcher's progress bar (tqdm): "run:  42%|####      | 2520/6000 [00:05<...]"
PROGRESS_RE = re.compile(r"run:\s+\d+%\|.*?\|\s*(\d+)/(\d+)")


def read_pty(fd: int, watch: Watch, lines: list[str]) -> None:
    """The launcher's stderr: progress lines (redrawn with \\r) and anything else it says."""
    buf = b""
    while True:
        try:
            data = os.read(fd, 4096)
        except OSError:
            break
        if not data:
            break
        buf += data
        parts = re.split(rb"[\r\n]", buf)
        buf = parts.pop()
        for raw in parts:
            text = raw.decode(errors="replace").replace("\x1b[K", "").strip()
            if not text:
                continue
            m = PROGRESS_RE.search(text)
            if m:
                watch.mark(int(m.group(1)))
            else:
                lines.append(text)


_HAS_NO_RECORD: list[bool] = []


def launch_has_no_record() -> bool:
    """Whether ``formation launch`` records by default and takes --no-record."""
    if not _HAS_NO_RECORD:
        out = subprocess.run([*formation_cmd(), "launch", "--help"], capture_output=True,
                             text=True, cwd=ROOT).stdout
        _HAS_NO_RECORD.append("--no-record" in out)
    return _HAS_NO_RECORD[0]


def formation_cmd() -> list[str]:
    exe = Path(sys.executable).parent / "formation"
    if exe.exists():
        return [str(exe)]
    found = shutil.which("formation")
    return [found] if found else [sys.executable, "-m", "tools"]


@dataclass
class RunResult:
    label: str
    n: int
    steps: int
    duration: float
    loop_s: float
    launch_s: float
    cpu_world_ms: float | None  # per step, over the loop
    cpu_agents_ms: float | None
    cpu_launcher_ms: float | None
    cpu_recorder_ms: float | None  # None: no recorder
    switches: float | None  # context switches per step, every thread of every process
    marks: int  # progress reports the CPU figures are fitted over
    rss_mean_mb: float
    rss_max_mb: float
    hwm_max_mb: float
    world_rss_mb: float
    threads: int
    cpu_total_s: float  # every process of the launch, start-up included
    foreign_share: float  # CPU used by processes not ours during the launch, in cores
    probe_ms: float = float("nan")  # the speed probe just before the launch
    agent_work_us: float | str = "n/a"  # the agent's own Python work per agent-step
    tries: int = 1  # launches this is the fastest of
    # (kind, thread name) -> (CPU ms, kernel ms, context switches) per step, all processes
    per_thread: dict = field(default_factory=dict)


LAST_SUMMARY: dict[str, dict] = {}  # label -> the summary of its last launch


def launch_once(label: str, config: Path, overrides: list[str], env: dict,
                timeout: float, record: Path | None = None,
                args: tuple[str, ...] = (), processes: int | None = None) -> RunResult:
    """One ``formation launch``; ``record``: the MCAP log to write (None: no recorder);
    ``args``: more of launch's options (``--mode realtime``, say); ``processes``: the agent
    processes to expect (default one per agent; fewer with ``--agents-per-process``)."""
    cmd = [*formation_cmd(), "launch", str(config), "--json", "--start-timeout", "180", *args]
    if record is not None:
        cmd += ["--record", str(record), "--overwrite"]
    elif launch_has_no_record():
        cmd += ["--no-record"]  # otherwise the launch writes runs/<name>-<time>.mcap
    for o in overrides:
        cmd += ["--set", o]
    master, slave = pty.openpty()
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    busy0, own0 = busy_seconds(), own_seconds()
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL,
                            start_new_session=True, env=env, cwd=ROOT)
    os.close(slave)
    watch = Watch(proc.pid)
    other: list[str] = []
    reader = threading.Thread(target=read_pty, args=(master, watch, other), daemon=True)
    sampler = threading.Thread(target=watch.run, daemon=True)
    reader.start()
    sampler.start()
    try:
        try:
            out, _ = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"{label}: no result within {timeout:g} s: {' '.join(cmd)}"
                               ) from None
        launch_s = time.perf_counter() - t0
    finally:
        watch.stop.set()
        if proc.poll() is None:  # the launcher stops its children on SIGINT, not SIGTERM
            stop_pid(proc, signal.SIGINT, grace=10.0)
        for p in watch.procs.values():  # anything the launcher left behind, by pid
            if cmdline(p.pid) == p.args:  # still that process (its run id is unique)
                LEFTOVERS.append(f"{label}: {p.kind} pid {p.pid} outlived the launcher")
                os.kill(p.pid, signal.SIGKILL)
        sampler.join(timeout=2)
        reader.join(timeout=2)
        os.close(master)
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    foreign = (busy_seconds() - busy0) - (own_seconds() - own0)
    if proc.returncode != 0:
        raise RuntimeError(f"{label}: exit status {proc.returncode}: {' '.join(cmd)}\n"
                           + "\n".join(other[-10:]))
    summary = json.loads(out.strip().splitlines()[-1])
    LAST_SUMMARY[label] = summary
    steps, loop_s = summary["steps"], summary["wall_time"]
    # CPU per step: the slope of CPU ticks against the step the launcher reported, fitted
    # over the loop's progress reports. The launcher may draw a report late when the CPUs
    # are saturated; a fit over every report averages that out.
    cpu = {}
    marks = [m for m in watch.marks if m[0] < steps]
    if len(marks) >= 3 and marks[-1][0] > marks[0][0]:  # fewer: too short to say
        xs = [m[0] for m in marks]
        for kind in ("world", "agent", "recorder", "launcher"):
            cpu[kind] = 1000.0 / TICK * _slope(xs, [m[1][kind] for m in marks])
        cpu["switches"] = _slope(xs, [m[1]["switches"] for m in marks])
    threads = {}
    tm = [m for m in watch.thread_marks if m[0] < steps]
    if len(tm) >= 2 and tm[-1][0] > tm[0][0]:
        (s0, a), (s1, b) = tm[0], tm[-1]
        for key, (t1, k1, c1) in b.items():
            t0, k0, c0 = a.get(key, (0, 0, 0))
            threads[key] = (1000.0 / TICK * (t1 - t0) / (s1 - s0),
                            1000.0 / TICK * (k1 - k0) / (s1 - s0), (c1 - c0) / (s1 - s0))
    agents = [p for p in watch.procs.values() if p.kind == "agent"]
    world = [p for p in watch.procs.values() if p.kind == "world"]
    expected = summary["agents"] if processes is None else processes
    if len(agents) != expected:
        raise RuntimeError(f"{label}: saw {len(agents)} agent processes, expected {expected}")
    rss = [p.peak_rss_kb * PAGE_MB for p in agents]
    return RunResult(
        label=label, n=summary["agents"], steps=steps, duration=summary["duration"],
        loop_s=loop_s, launch_s=launch_s, cpu_world_ms=cpu.get("world"),
        cpu_agents_ms=cpu.get("agent"), cpu_launcher_ms=cpu.get("launcher"),
        cpu_recorder_ms=cpu.get("recorder") if record else None, marks=len(marks),
        switches=cpu.get("switches"), per_thread=threads,
        rss_mean_mb=statistics.fmean(rss), rss_max_mb=max(rss),
        hwm_max_mb=max(p.hwm_kb for p in agents) * PAGE_MB,
        world_rss_mb=world[0].peak_rss_kb * PAGE_MB if world else float("nan"),
        threads=max(p.threads for p in agents),
        cpu_total_s=(ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime),
        foreign_share=max(foreign, 0.0) / launch_s)


def _slope(xs: list[float], ys: list[float]) -> float:
    mx, my = statistics.fmean(xs), statistics.fmean(ys)
    sxx = sum((x - mx) ** 2 for x in xs)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx


def simulate_once(config: Path, overrides: list[str], repeat: int) -> float:
    from world import scenario, simulator

    sc = scenario.load(config, overrides)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        simulator.simulate(sc)
        best = min(best, time.perf_counter() - t0)
    return best


# --------------------------------------------------------------------------------------------


def parse_durations(text: str) -> dict[int, float]:
    out = {}
    for part in text.split(","):
        n, _, s = part.partition("=")
        out[int(n)] = float(s)
    return out


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def main(argv: list[str] | None = None) -> int:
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
    # internal: the two ends of the round-trip measurement
    ap.add_argument("--role", choices=("echo", "ping", "sink", "source"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--express", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    ap.add_argument("--count", type=int, default=2000, help=argparse.SUPPRESS)
    ap.add_argument("--warmup", type=int, default=200, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.role == "echo":
        return role_echo(args.endpoint)
    if args.role == "ping":
        return role_ping(args.endpoint, args.count, args.warmup)
    if args.role == "sink":
        return role_sink(args.endpoint, args.count)
    if args.role == "source":
        return role_source(args.endpoint, args.count, args.express)

    import numpy as np

    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    for kv in args.env:
        k, sep, v = kv.partition("=")
        if not sep:
            ap.error(f"--env {kv}: expected KEY=VALUE")
        env[k] = v

    durations = parse_durations(args.durations)
    if args.quick:
        durations = {2: 3.0, 10: 3.0}
        args.no_chain = True
        args.recorder_row = False
        args.rtt_count = min(args.rtt_count, 1000)
        args.tput_count = min(args.tput_count, 5000)
    only = {int(x) for x in args.only.split(",")} if args.only else None

    print(f"Python {platform.python_version()}, numpy {np.__version__}, eclipse-zenoh "
          f"{metadata.version('eclipse-zenoh')}")
    print(f"CPU: {cpu_model()}, {os.cpu_count()} logical cores; "
          f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')}; formation-lab {git_state()}")
    probe0 = quiet_start(args.wait_quiet)
    if args.env:
        print("extra environment: " + " ".join(args.env))
    print()

    rtts = [measure_rtt(args.rtt_count, 200, env) for _ in range(max(args.repeat, 1))]
    rtt = min(rtts, key=lambda x: x["p50_us"])
    print(f"Zenoh round trip, 2 Python processes on loopback (echo = listening peer, ping = "
          f"client), express, {PAYLOAD} B, {rtt['count']} round trips (best p50 of "
          f"{len(rtts)} measurements: " + ", ".join(f"{x['p50_us']:.0f}" for x in rtts)
          + " us):")
    print(f"  p50 {rtt['p50_us']:.0f} us, p99 {rtt['p99_us']:.0f} us, mean "
          f"{rtt['mean_us']:.0f} us, min {rtt['min_us']:.0f} us; CPU per round trip: client "
          f"{rtt['client_cpu_us_per_rt']:.0f} us, echo {rtt['echo_cpu_us_per_rt']:.0f} us")
    tput = {e: measure_throughput(args.tput_count, e, env) for e in (True, False)}
    print(f"Zenoh one-way stream, client -> listening peer, {args.tput_count} messages of "
          f"{PAYLOAD} B as fast as BLOCK allows, received through a callback and a queue:")
    for e, t in tput.items():
        print(f"  {'express    ' if e else 'not express'}: sender {t['source']['cpu_us']:.1f} "
              f"us CPU per message, receiver {t['sink']['cpu_us']:.1f} us CPU per message, "
              f"{t['sink']['wall_us']:.1f} us per message")
    print(flush=True)

    tmp = tempfile.TemporaryDirectory(prefix="bench-distributed-")
    plan: list[tuple[str, Path, list[str], bool]] = []
    paper = {2: ROOT / "configs/paper_two_agents.toml", 10: ROOT / "configs/paper_ten_agents.toml"}
    for n, dur in sorted(durations.items()):
        if only and n not in only:
            continue
        over = [f"scenario.duration={dur:g}"]
        if n in paper:
            plan.append((f"paper_{n}", paper[n], over, False))
            if n == 10 and args.recorder_row:
                plan.append(("paper_10r", paper[n], over, True))
        if n not in paper or not args.no_chain:
            path = Path(tmp.name) / f"chain{n}.toml"
            path.write_text(chain_toml(n, dur))
            plan.append((f"chain{n}", path, [], False))

    results: list[tuple[RunResult, float]] = []
    floors: dict[int, dict | str] = {}
    floors_few: dict[int, dict | str] = {}
    problems: list[str] = []
    try:
        for label, path, over, record in plan:
            best = None
            for rep in range(args.repeat):
                waited, share = wait_quiet(min(15.0, args.wait_quiet))
                probe = speed_probe()
                print(f"running {label} #{rep + 1} (waited {waited:.0f} s for quiet CPUs, "
                      f"other load {100 * share:.0f}%, probe {probe:.0f} ms) ...",
                      file=sys.stderr, flush=True)
                try:
                    log = Path(tmp.name) / f"{label}.mcap" if record else None
                    r = launch_once(label, path, over, env, args.timeout, record=log)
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
            if best is None:
                continue
            best.tries = args.repeat
            if best.n not in floors:
                floors[best.n] = measure_floor(best.n, best.steps, args.repeat, env)
                if best.n > FLOOR_PEERS + 1:  # what beacons to nearby agents only would give
                    floors_few[best.n] = measure_floor(best.n, best.steps, 1, env,
                                                       peers=FLOOR_PEERS)
            sim = simulate_once(path, over, repeat=3)
            best.agent_work_us = agent_work(path, over)
            results.append((best, sim))
    finally:
        tmp.cleanup()

    header = (f"{'scenario':<9} {'N':>3} {'steps':>5} {'loop s':>7} {'steps/s':>7} "
              f"{'RTF':>6} {'ms/step':>8} {'start s':>7} {'CPU ms/step':>12} "
              f"{'us/msg':>6} {'RSS MB':>11} {'sim st/s':>8} {'sim RTF':>7} {'x':>5} "
              f"{'floor':>6} {'of':>5}")
    print(header)
    print(f"{'':<50} {'world+agents':>12} {'':>6} {'mean/max':>11} {'':>8} {'':>7} "
          f"{'slower':>5} {'RTF':>6} {'floor':>5}")
    print("-" * len(header))
    for r, sim in results:
        sps = r.steps / r.loop_s
        rtf = r.duration / r.loop_s
        msgs = r.n * (r.n - 1) + 2 * r.n  # beacon deliveries + senses + commands, per step
        if r.cpu_world_ms is not None:
            cpu = f"{r.cpu_world_ms:.1f}+{r.cpu_agents_ms:.1f}"
            per_msg = f"{1000 * (r.cpu_world_ms + r.cpu_agents_ms) / msgs:.0f}"
        else:
            cpu, per_msg = "-", "-"
        flag = "*" if r.foreign_share > 0.1 else " "
        print(f"{r.label + flag:<9} {r.n:>3} {r.steps:>5} {r.loop_s:>7.2f} {sps:>7.0f} "
              f"{rtf:>6.2f} {1000 * r.loop_s / r.steps:>8.2f} "
              f"{r.launch_s - r.loop_s:>7.1f} {cpu:>12} {per_msg:>6} "
              f"{r.rss_mean_mb:>5.1f}/{r.rss_max_mb:<5.1f} {r.steps / sim:>8.0f} "
              f"{r.duration / sim:>7.1f} {r.loop_s / sim:>5.0f} "
              + (f"{floors[r.n]['rtf']:>6.2f} {100 * rtf / floors[r.n]['rtf']:>4.0f}%"
                 if isinstance(floors.get(r.n), dict) else f"{'-':>6} {'-':>5}"))
    print()
    print("RTF: real-time factor, simulated seconds per wall-clock second of the stepping loop.")
    print("start s: launch wall time minus loop wall time (start-up and shutdown).")
    print("CPU ms/step: CPU time of the world and of all agents together per step, over the "
          "loop.")
    print("us/msg: that CPU divided by the messages delivered per step, N(N-1) beacons + N "
          "senses + N commands.")
    print("RSS: peak VmRSS per agent process (sampled every 0.1 s), mean/max.")
    print("sim: the reference simulator on the same scenario (one process, no messages); "
          "x slower: loop time / simulator time.")
    print("floor: the same messages per step between N + 1 processes with nothing else "
          "(bench/message_floor.py), the fastest of the repeats; of floor: RTF / floor RTF.")
    print("*: other processes used more than 0.1 cores during that launch; the row is "
          "disturbed.")
    print(f"Each row is the fastest of {args.repeat} launches; the simulator is the best of 3.")
    if any(r.cpu_recorder_ms is not None for r, _ in results):
        print("Launches run without the MCAP recorder (--no-record), except paper_10r, which "
              "records (one more process that receives every message).")
    else:
        print("Launches run without the MCAP recorder (--no-record).")
    print()
    for r, _ in results:
        print(f"{r.label}: best of {r.tries} launches (probe {r.probe_ms:.0f} ms); world "
              f"peak RSS {r.world_rss_mb:.1f} MB; agent VmHWM max "
              f"{r.hwm_max_mb:.1f} MB; {r.threads} threads per agent process; launcher CPU "
              f"{_fmt(r.cpu_launcher_ms)} ms/step; "
              + ("" if r.cpu_recorder_ms is None else
                 f"recorder CPU {r.cpu_recorder_ms:.2f} ms/step; ")
              + f"CPU fitted over {r.marks} progress "
              f"reports; CPU of every process of the launch {r.cpu_total_s:.1f} s (start-up "
              f"included) in {r.launch_s:.1f} s; other processes used "
              f"{r.foreign_share:.2f} cores meanwhile")
        if r.switches is not None:
            print(f"  context switches per step (every thread of the world and the agents): "
                  f"{r.switches:.0f}, {r.switches / r.n:.0f} per agent")
        for kind, count in (("agent", r.n), ("world", 1)):
            rows = sorted(((name, v) for (k, name), v in r.per_thread.items() if k == kind),
                          key=lambda x: -x[1][0])
            rows = [(name, v) for name, v in rows if v[0] >= 0.005 * count]
            if rows:
                print(f"  {kind} threads, per {kind}-step (CPU ms, kernel part, switches): "
                      + "; ".join(f"{name} {v[0] / count:.3f} ({v[1] / count:.3f}) "
                                  f"{v[2] / count:.1f}" for name, v in rows))
        if isinstance(r.agent_work_us, float) and r.cpu_agents_ms:
            share = 100 * r.agent_work_us * r.n / (1000 * r.cpu_agents_ms)
            print(f"  the agent's own Python work (in-process, no Zenoh): "
                  f"{r.agent_work_us:.0f} us per agent-step = {share:.0f}% of the agents' "
                  f"measured CPU per step")
        else:
            print(f"  the agent's own Python work: {r.agent_work_us}")
    for n, f in sorted(floors.items()):
        if isinstance(f, dict):
            print(f"floor N = {n}: {f['steps']} steps, RTF of each repeat "
                  + ", ".join(f"{x:.2f}" for x in f["all_rtf"])
                  + f"; CPU per step of the fastest: world {f['world_cpu_ms']:.2f} ms, agents "
                  f"{f['agents_cpu_ms']:.2f} ms")
        else:
            print(f"floor N = {n}: {f}")
        few = floors_few.get(n)
        if isinstance(few, dict):
            print(f"  if each agent heard only {few['peers']} others: RTF {few['rtf']:.2f}; CPU "
                  f"per step: world {few['world_cpu_ms']:.2f} ms, agents "
                  f"{few['agents_cpu_ms']:.2f} ms")
        elif few is not None:
            print(f"  if each agent heard only {FLOOR_PEERS} others: {few}")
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
