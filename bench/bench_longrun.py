"""Long runs (issue 11, point 7): does every process's memory plateau, do its file
descriptors stay flat?

Run from the repository root (the run lasts --minutes, 10 by default, plus start-up):

    python bench/bench_longrun.py [--minutes 10] [--every 5] [--out bench/out/longrun]

One realtime launch of the paper's ten agents (recorder on) for that long; every --every
seconds each process's resident memory (VmRSS, and RssAnon: what it allocated itself) and its
open file descriptors are read from /proc. Written: ``longrun.csv`` (every sample) and
``longrun.png`` (the curves). Printed: per process kind, memory at the end of the first
minute, at half time and at the end; the growth over the first half (the baseline, which
holds the warm-up) against the second half; and the file descriptors' range.

The world keeps the run's record (the trajectory the summary is computed from) in arrays
sized for the whole run, whose pages become resident as the steps are written: its growth is
compared with that record's size, predicted from the arrays' shapes (world/trajectory.py),
and the rest must plateau like every other process.
"""

from __future__ import annotations

import argparse
import csv
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from launch_run import formation_cmd  # noqa: E402
from machine import cpu_model, git_state  # noqa: E402
from procwatch import children_of, cmdline, read_status, stop_pid  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "paper_ten_agents.toml"
PLATEAU_MB = 1.0  # second-half growth of a process that plateaus (allocator noise is less)


def record_bytes_per_step(n: int) -> int:
    """What world/trajectory.py's arrays hold per step: z, v, u, gamma, beta (n x 2 floats
    each), active (n x n bools), amax (n bools)."""
    return 5 * n * 2 * 8 + n * n + n


def fds(pid: int) -> int | None:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def kind_of(args: list[str]) -> str | None:
    if args[1:3] == ["-m", "world"]:
        return "world"
    if args[1:3] == ["-m", "agent"]:
        return "agent " + args[args.index("--id") + 1] if "--id" in args else "agent"
    if args[1:4] == ["-m", "tools", "record"]:
        return "recorder"
    return None


class Sampler:
    def __init__(self, launcher: int, every: float) -> None:
        self.launcher, self.every = launcher, every
        self.procs: dict[int, tuple[str, list[str]]] = {}
        self.rows: list[dict] = []
        self.t0 = time.monotonic()
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.wait(self.every):
            for c in children_of(self.launcher):
                if c not in self.procs:
                    args = cmdline(c)
                    k = kind_of(args)
                    if k:
                        self.procs[c] = (k, args)
            t = time.monotonic() - self.t0
            for pid, (k, args) in self.procs.items():
                st, fd = read_status(pid, ("VmRSS", "RssAnon")), fds(pid)
                if st and fd is not None and cmdline(pid) == args:
                    self.rows.append({"t": round(t, 1), "process": k, "pid": pid,
                                      "rss_kb": st.get("VmRSS", 0),
                                      "anon_kb": st.get("RssAnon", 0), "fds": fd})


def run_launch(minutes: float, every: float, tmp: Path) -> tuple[Sampler, str]:
    cmd = [*formation_cmd(), "launch", str(CONFIG), "--mode", "realtime", "--json",
           "--set", f"scenario.duration={minutes * 60:g}", "--record", str(tmp / "long.mcap"),
           "--overwrite"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, start_new_session=True, cwd=ROOT, text=True)
    s = Sampler(proc.pid, every)
    th = threading.Thread(target=s.run, daemon=True)
    th.start()
    try:
        out, err = proc.communicate(timeout=minutes * 60 + 300)
    except subprocess.TimeoutExpired:
        stop_pid(proc, signal.SIGINT, grace=10.0)
        raise SystemExit("bench_longrun: the launch did not end in time") from None
    finally:
        s.stop.set()
        th.join(timeout=every + 2)
    if proc.returncode != 0:
        raise SystemExit(f"bench_longrun: the launch failed ({proc.returncode}): "
                         f"{err.strip().splitlines()[-1:] or ''}")
    return s, out


def at(rows: list[dict], t: float, key: str) -> float:
    """The value of the sample nearest to time t (from run start) [MB or count]."""
    best = min(rows, key=lambda r: abs(r["t"] - t))
    return best[key] / 1024 if key.endswith("_kb") else best[key]


def trend(rows: list[dict], t0: float, t1: float, key: str) -> float:
    """Growth over [t0, t1] of the least-squares line through the samples [MB]. Two samples
    read the swings: the recorder's memory goes up and down by 10-20 MB with its backlog
    (measured on a quiet machine: 89-111 MB over 5 min with no trend)."""
    pts = [(r["t"], r[key] / 1024) for r in rows if t0 <= r["t"] <= t1]
    if len(pts) < 2:
        return 0.0
    fit = statistics.linear_regression([t for t, _ in pts], [m for _, m in pts])
    return fit.slope * (t1 - t0)


def table(rows: list[dict], steps_per_s: float, n: int) -> list[str]:
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["process"], []).append(r)
    t_end = max(r["t"] for r in rows)
    agents = sorted(k for k in by if k.startswith("agent"))
    lines = [f"{'process':<10} {'RSS 1 min':>9} {'half':>7} {'end':>7} {'trend 1st half':>15} "
             f"{'2nd half':>9} {'anon 2nd':>9} {'swing 2nd':>10} {'fds':>7}  plateau"]

    def line(label: str, groups: list[list[dict]], expect_mb: float = 0.0) -> str:
        first = [r for g in groups for r in g]
        t_start = min(r["t"] for r in first)
        mid = (t_start + t_end) / 2
        vals = {q: max(at(g, q, "rss_kb") for g in groups) for q in (t_start + 60, mid, t_end)}
        g1 = max(trend(g, t_start + 60, mid, "rss_kb") for g in groups)
        g2 = max(trend(g, mid, t_end, "rss_kb") for g in groups)
        a2 = max(trend(g, mid, t_end, "anon_kb") for g in groups)
        swing = max(max(r["rss_kb"] for r in g if r["t"] >= mid)
                    - min(r["rss_kb"] for r in g if r["t"] >= mid) for g in groups) / 1024
        f = [r["fds"] for r in first]
        ok = g2 - expect_mb <= PLATEAU_MB
        return (f"{label:<10} {vals[t_start + 60]:>8.1f}M {vals[mid]:>6.1f}M {vals[t_end]:>6.1f}M "
                f"{g1:>14.2f}M {g2:>8.2f}M {a2:>8.2f}M {swing:>9.2f}M {min(f):>3}-{max(f):<3}  "
                f"{'yes' if ok else 'NO'}" + (f" (record {expect_mb:.2f} MB expected)"
                                                if expect_mb else ""))

    half_steps = (t_end - (t_end + min(r["t"] for r in by["world"])) / 2) * steps_per_s
    record = record_bytes_per_step(n) * half_steps / 2**20
    lines.append(line("world", [by["world"]], record))
    lines.append(line("agents", [by[a] for a in agents]))
    if "recorder" in by:
        lines.append(line("recorder", [by["recorder"]]))
    return lines


def plot(samples: list[dict], out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True, constrained_layout=True)
    for k in sorted({r["process"] for r in samples}):
        rows = [r for r in samples if r["process"] == k]
        style = dict(color="#bbbbbb", lw=0.8) if k.startswith("agent") else dict(lw=1.6)
        lab = None if k.startswith("agent") and k != "agent 1" else (
            "agents" if k.startswith("agent") else k)
        a1.plot([r["t"] / 60 for r in rows], [r["rss_kb"] / 1024 for r in rows], label=lab,
                **style)
        a2.plot([r["t"] / 60 for r in rows], [r["fds"] for r in rows], label=lab, **style)
    a1.set_ylabel("resident memory [MB]")
    a2.set_ylabel("open file descriptors")
    a2.set_xlabel("wall-clock time [min]")
    a1.legend(fontsize="small")
    fig.suptitle("A realtime ten-agent run: memory and file descriptors of every process")
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--every", type=float, default=5.0, help="seconds between samples")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "longrun")
    ap.add_argument("--from", dest="csv", type=Path, default=None,
                    help="judge and plot a run measured before (its longrun.csv) instead")
    a = ap.parse_args(argv)
    if a.csv is not None:
        with open(a.csv, newline="") as f:
            rows = [{**r, "t": float(r["t"]), "pid": int(r["pid"]), "rss_kb": int(r["rss_kb"]),
                     "anon_kb": int(r["anon_kb"]), "fds": int(r["fds"])}
                    for r in csv.DictReader(f)]
        print("\n".join(table(rows, 100.0, 10)))
        plot(rows, a.csv.with_suffix(".png"))
        return 0
    if a.minutes < 2:
        ap.error("--minutes: at least 2 (the first minute is warm-up)")
    a.out.mkdir(parents=True, exist_ok=True)
    print(f"# bench_longrun: {a.minutes:g} min realtime, paper ten agents, recorder on; "
          f"{cpu_model()}, {os.cpu_count()} CPUs, code {git_state()}, "
          f"load {os.getloadavg()[0]:.1f} at start", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        s, out = run_launch(a.minutes, a.every, Path(tmp))
    with open(a.out / "longrun.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["t", "process", "pid", "rss_kb", "anon_kb", "fds"])
        w.writeheader()
        w.writerows(s.rows)
    plot(s.rows, a.out / "longrun.png")
    print("\n".join(table(s.rows, 100.0, 10)))
    print(f"# samples: {len(s.rows)} in {a.out / 'longrun.csv'}; curves: {a.out / 'longrun.png'}; "
          f"load {os.getloadavg()[0]:.1f} at the end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
