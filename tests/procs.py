"""Helpers for tests that run real processes: children by pid, readiness over Zenoh."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import zenoh

ROOT = Path(__file__).resolve().parents[1]


def env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}


def start(*args: str, **kw) -> subprocess.Popen:
    """``python -m tools ARGS`` (the formation command) in a session of its own."""
    return subprocess.Popen([sys.executable, "-m", "tools", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env(), cwd=ROOT, start_new_session=True, **kw)


def start_module(module: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", module, *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env(), cwd=ROOT, start_new_session=True)


def cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")[:-1]
    except OSError:
        return []


def children(pid: int) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            stat = (p / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            out.append(int(p.name))
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def wait_for(predicate, timeout: float, what: str, interval: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def run_processes(launcher: subprocess.Popen, n_agents: int, timeout: float = 30.0) -> dict:
    """Wait until the launcher has its world and N agents; return {'world': pid,
    'agents': {id: pid} (a host's pid for each of its agents), 'run': run id, 'endpoint':
    endpoint}."""

    def found():
        kids = children(launcher.pid)
        world, agents = None, {}
        for pid in kids:
            cl = cmdline(pid)
            if "world" in cl and "-m" in cl:
                world = pid
            elif "agent" in cl and "-m" in cl:  # an agent, or a host of several
                from agent.options import agent_ids

                agents |= dict.fromkeys(agent_ids(cl[cl.index("--id") + 1]), pid)
        if world and len(agents) == n_agents:
            cl = cmdline(next(iter(agents.values())))
            creds = cl[cl.index("--credentials") + 1] if "--credentials" in cl else None
            return {"world": world, "agents": agents, "run": cl[cl.index("--run") + 1],
                    "endpoint": cl[cl.index("--connect") + 1], "credentials": creds}
        return None

    return wait_for(found, timeout, f"a world and {n_agents} agent processes")


def client_config(endpoint: str, credentials: str | None = None,
                  principal: str = "recorder") -> zenoh.Config:
    """A client of ``endpoint``; with the run's ``credentials`` (a launch makes them in its
    temporary directory) as one of its principals, else with none."""
    if credentials:
        c = zenoh.Config.from_file(str(Path(credentials) / f"{principal}.json5"))
    else:
        c = zenoh.Config()
        c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return c


def wait_running(endpoint: str, run: str, min_step: int = 1, timeout: float = 30.0,
                 credentials: str | None = None) -> int:
    """Block until the world of ``run`` reports a step >= min_step; return that step (as
    the run's recorder, when the run is closed)."""
    from agent.protocol import Keys, ProtocolError, Status

    steps: list[int] = []

    def on_status(sample):
        try:
            st = Status.decode(sample.payload.to_bytes())
        except ProtocolError:
            return
        if st.state == "running":
            steps.append(st.step)

    def connect():
        try:
            return zenoh.open(client_config(endpoint, credentials))
        except zenoh.ZError:  # the world is not listening yet
            return None

    with wait_for(connect, timeout, f"a Zenoh session with {endpoint}", 0.1) as session:
        sub = session.declare_subscriber(Keys(run).status, on_status)
        try:
            wait_for(lambda: steps and steps[-1] >= min_step, timeout, f"run {run} to step")
        finally:
            sub.undeclare()
    return steps[-1]


def wait_step(found: dict, min_step: int = 1, timeout: float = 30.0) -> int:
    """``wait_running`` for the run ``run_processes`` found (closed or open)."""
    return wait_running(found["endpoint"], found["run"], min_step, timeout,
                        credentials=found.get("credentials"))


def stop(proc: subprocess.Popen) -> None:
    """Make sure a process we started is gone (by pid)."""
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=10)
