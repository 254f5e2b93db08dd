"""Benchmark: what the correlated latency model costs (issue 18). Not a test: run it and read
the tables.

    python bench/bench_bursts.py [--quick] [--log RT.mcap] [--wait-quiet 60]

In one run, on the ten-agent paper scenario (60 s, 6000 steps), each figure beside its
baseline measured in the same run:
- the batched engine (``summarize_batch``, B runs in one batch), without stalls and with
  stalls on every process (every agent and the world, at the rate and lengths below), and with
  every part of the model on (tests/data/every_latency_component.toml): runs per second and the
  ratio to the plain model; target: stalls at least half as fast (ratio >= 0.5);
- the reference simulator, plain and with every part on (docs/latency.md quotes this ratio);
- the fit (``formation latency fit``'s estimation, world/latency_fit.py) of a ten-agent 60 s
  realtime log, and the whole command with its check of 5 draws; target: the fit under 10 s.
  Without ``--log`` the benchmark records that log itself (``formation launch --mode
  realtime``, 60 s).

``--quick`` runs 10 s scenarios and B = 20 and fits a 10 s log: a check that the script works.
"""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from machine import busy_seconds, cpu_model, git_state, quiet_start  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TEN = ROOT / "configs" / "paper_ten_agents.toml"
EVERY = ROOT / "tests" / "data" / "every_latency_component.toml"
# stalls on every process: each agent and the world, about twice a second, 20 ms to 1 s
# (the [latency.stalls] table is the world's too, as it has none of its own)
STALLS = {"seed": 3, "stalls": {"rate": 2.0, "length": {"pareto": 1.5, "min": 0.02, "max": 1.0}}}


def scenarios(latency: dict | None, count: int, duration: float):
    from world import scenario

    sc = scenario.load(TEN, [f"scenario.duration={duration:g}"])
    if latency is not None:
        sc = scenario.from_dict({**dict(sc.resolved), "latency": latency}, where="bench")
    return [dataclasses.replace(sc, latency=dataclasses.replace(sc.latency, seed=s, _memo={}))
            for s in range(count)]


def every_part() -> dict:
    return tomllib.loads(EVERY.read_text())["latency"]


def best(repeat: int, fn) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_engine(count: int, duration: float, repeat: int) -> list[tuple[str, float]]:
    from world.batch import summarize_batch

    out = []
    for name, lat in (("plain (the scenario's own)", None), ("stalls on every process", STALLS),
                      ("every part", every_part())):
        scs = scenarios(lat, count, duration)
        summarize_batch(scs[:2])  # warm: imports, caches
        t = best(repeat, lambda scs=scs: summarize_batch(scs))
        out.append((name, count / t))
    return out


def bench_reference(duration: float, repeat: int) -> list[tuple[str, float]]:
    from world import simulator

    out = []
    for name, lat in (("plain (the scenario's own)", None), ("every part", every_part())):
        sc = scenarios(lat, 1, duration)[0]
        t = best(repeat, lambda sc=sc: simulator.simulate(
            dataclasses.replace(sc, latency=dataclasses.replace(sc.latency, _memo={}))))
        out.append((name, t))
    return out


def record_log(path: Path, duration: float) -> None:
    r = subprocess.run([sys.executable, "-m", "tools", "launch", str(TEN), "--mode", "realtime",
                        "--set", f"scenario.duration={duration:g}", "--record", str(path)],
                       capture_output=True, text=True, cwd=ROOT)
    if r.returncode not in (0, 1):
        raise SystemExit(f"bench: the realtime launch failed: {r.stderr.strip()[-300:]}")


def bench_fit(log: Path, repeat: int) -> tuple[float, float, int, int]:
    from tools.log.reader import open_log
    from world import latency_fit
    from world.fates import fates_from_log

    lg = open_log(log)
    sc = lg.scenario
    t0 = time.perf_counter()
    fates = fates_from_log(lg)
    read = time.perf_counter() - t0
    fit = best(repeat, lambda: latency_fit.fit(fates, sc.ids, sc.steps, sc.dt, sc.beacon_links(),
                                               seed=sc.latency.seed, states=3))
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "tools", "latency", "fit", str(log), "--draws", "5"],
                       capture_output=True, text=True, cwd=ROOT)
    command = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"bench: formation latency fit failed: {r.stderr.strip()[-300:]}")
    return read + fit, command, sc.n, sc.steps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--log", type=Path, help="a ten-agent realtime log to fit (else recorded)")
    ap.add_argument("--wait-quiet", type=float, default=0.0, metavar="S")
    a = ap.parse_args(argv)
    duration, count, repeat = (10.0, 20, 1) if a.quick else (60.0, 200, 2)
    waited = quiet_start(a.wait_quiet) if a.wait_quiet else None
    print(f"# bench_bursts  {git_state()}  {cpu_model()}  "
          f"{'quick' if a.quick else 'full'}; waited for quiet: {waited}")
    busy0 = busy_seconds()

    print(f"\n## Batched engine: {count} runs of {duration:g} s in one batch, one process\n")
    rows = bench_engine(count, duration, repeat)
    base = rows[0][1]
    print("| latency model | runs/s | ratio to plain | target |\n|---|---|---|---|")
    for name, rate in rows:
        target = "ratio >= 0.5" if name.startswith("stalls") else ""
        verdict = ("" if not target else (" (met)" if rate / base >= 0.5 else " (**missed**)"))
        print(f"| {name} | {rate:.2f} | {rate / base:.2f} | {target}{verdict} |")

    print(f"\n## Reference simulator: one run of {duration:g} s\n")
    ref = bench_reference(duration, repeat)
    print("| latency model | seconds | ratio to plain |\n|---|---|---|")
    for name, t in ref:
        print(f"| {name} | {t:.2f} | {t / ref[0][1]:.2f} |")

    with tempfile.TemporaryDirectory() as tmp:
        log = a.log
        if log is None:
            log = Path(tmp) / "rt.mcap"
            record_log(log, duration)
        fit, command, n, steps = bench_fit(log, repeat)
    print(f"\n## Fit of a realtime log: {n} agents, {steps} steps ({log if a.log else 'recorded'})"
          "\n")
    print("| what | seconds | target |\n|---|---|---|")
    print(f"| read the fates + fit (world/latency_fit.py) | {fit:.2f} | < 10 s"
          f"{' (met)' if fit < 10 else ' (**missed**)'} |")
    print(f"| `formation latency fit LOG --draws 5` (the whole command) | {command:.2f} | |")
    print(f"\nother processes' CPU during the run: {busy_seconds() - busy0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
