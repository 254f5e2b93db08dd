"""Watching the processes of a launch from /proc: their children, memory, CPU ticks, context
switches and threads, and stopping a process by its pid (shared by the distributed benches)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path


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

