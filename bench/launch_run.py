"""One ``formation launch`` watched from outside: its wall time, the summary it prints, the CPU
per step of the world, agents, recorder and launcher (fitted against the step its progress
line reports), context switches, per-thread CPU and each process's peak memory."""

from __future__ import annotations

import json
import os
import pty
import re
import resource
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from machine import busy_seconds, own_seconds
from procwatch import Watch, cmdline, stop_pid

ROOT = Path(__file__).resolve().parents[1]
TICK = os.sysconf("SC_CLK_TCK")
PAGE_MB = 1.0 / 1024  # VmRSS is in kB
LEFTOVERS: list[str] = []  # processes a launcher left running (killed by pid, reported)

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

