"""Sensing apart from communication (issue 10): what the graph-scoped message pattern buys.

Run from the repository root, nothing else running (about 10 minutes on two cores):

    python bench/bench_sensing.py [--repeat 2] [--quick]

In one run, beside the floors (bench/message_floor.py: the messages of lockstep steps between
N + 1 processes and nothing else), every-agent-hears-every-other and graph-scoped (each agent
hearing 2 others, as in the swarm scenarios):

- lockstep launches (``formation launch --json``) of the paper's ten agents, swarm_50 and
  swarm_100, in sensor mode (the default) and beacons mode, with and without the recorder:
  real-time factor, ms per step, deliveries per step (counted where received), CPU per step
  (world, agents, recorder), resident memory per agent process (peak, mean and max), and the
  start-up (every agent ready);
- a realtime run of swarm_50 at 100 Hz: the share of agent-steps that missed their deadline;
- a recorded swarm_100 lockstep run: messages in the log against messages sent, by kind.

Then the targets of the issue, each with what was measured and whether it was met. Rows where
other processes used more than 0.1 cores during the launch are flagged with ``*``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from baselines import measure_floor  # noqa: E402
from launch_run import LAST_SUMMARY, launch_once  # noqa: E402
from machine import quiet_start  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
SCENARIOS = {"paper_10": (CONFIGS / "paper_ten_agents.toml", 10.0),
             "swarm_50": (CONFIGS / "swarm_50.toml", 4.0),
             "swarm_100": (CONFIGS / "swarm_100.toml", 2.0)}
TARGETS = [  # (what, row label, key, op, value)
    ("paper ten agents, lockstep, sensor mode, no recorder", "paper_10 sensor", "rtf", ">=", 4.0),
    ("the same with the recorder", "paper_10 sensor +rec", "rtf", ">=", 3.0),
    ("swarm_50, lockstep", "swarm_50 sensor", "rtf", ">=", 1.0),
    ("swarm_100, lockstep", "swarm_100 sensor", "rtf", ">=", 0.4),
    ("agent process resident memory [MB], swarm_100", "swarm_100 sensor", "rss_max", "<=", 40.0),
    ("100 agents up [s]", "swarm_100 sensor", "start_up", "<", 30.0),
]


def launch(label: str, config: Path, duration: float, mode: str, record: bool, repeat: int,
           tmp: Path) -> dict:
    """The fastest of ``repeat`` lockstep launches, with its summary."""
    best = None
    for k in range(repeat):
        log = tmp / f"{label.replace(' ', '_')}-{k}.mcap" if record else None
        r = launch_once(label, config, [f"scenario.duration={duration}",
                                        f"sensing.mode={mode}"], dict(os.environ), 900,
                        record=log)
        if best is None or r.loop_s < best[0].loop_s:
            best = (r, log)
    r, log = best
    summary = LAST_SUMMARY.get(label, {})
    return {"label": label, "rtf": r.duration / r.loop_s, "ms_step": 1000 * r.loop_s / r.steps,
            "deliveries": summary.get("deliveries", {}).get("per_step"),
            "start_up": summary.get("start_up"), "cpu_world": r.cpu_world_ms,
            "cpu_agents": r.cpu_agents_ms, "cpu_recorder": r.cpu_recorder_ms,
            "rss_mean": r.rss_mean_mb, "rss_max": r.rss_max_mb, "foreign": r.foreign_share,
            "log": log, "summary": summary}


def floors(ns: list[int], steps: int, repeat: int) -> list[dict]:
    out = []
    for n in ns:
        for peers in (None, 2):
            m = measure_floor(n, steps, repeat, dict(os.environ), peers=peers)
            out.append({"n": n, "peers": "all" if peers is None else peers,
                        **(m if isinstance(m, dict) else {"rtf": float("nan"), "note": m})})
    return out


def log_counts(path: Path) -> Counter:
    from mcap.reader import make_reader

    kinds: Counter = Counter()
    with open(path, "rb") as f:
        for _, ch, _ in make_reader(f).iter_messages():
            parts = ch.topic.split("/")
            if ch.topic.startswith("formation/") and len(parts) >= 3:
                kinds[parts[2]] += 1
    return kinds


def _f(x, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=2, help="launches per row (fastest kept)")
    ap.add_argument("--quick", action="store_true", help="shorter runs, one launch per row")
    args = ap.parse_args(argv)
    repeat = 1 if args.quick else args.repeat
    scale = 0.3 if args.quick else 1.0
    print(quiet_start("bench_sensing"))
    with tempfile.TemporaryDirectory(prefix="bench-sensing-") as tmpdir:
        tmp = Path(tmpdir)
        print("\nFloors (the messages of lockstep steps alone):")
        print(f"{'N':>4} {'hears':>6} {'rtf':>7} {'world ms/step':>14} {'agents ms/step':>15}")
        fl = floors([10, 50, 100], 300 if args.quick else 600, repeat)
        for m in fl:
            print(f"{m['n']:>4} {m['peers']!s:>6} {m['rtf']:>7.2f} "
                  f"{_f(m.get('world_cpu_ms')):>14} {_f(m.get('agents_cpu_ms')):>15}")
        rows = []
        plan = [("paper_10", "sensor", False), ("paper_10", "sensor", True),
                ("paper_10", "beacons", False), ("paper_10", "beacons", True),
                ("swarm_50", "sensor", False), ("swarm_50", "beacons", False),
                ("swarm_50", "sensor", True), ("swarm_100", "sensor", False),
                ("swarm_100", "sensor", True)]
        for name, mode, record in plan:
            config, duration = SCENARIOS[name]
            label = f"{name} {mode}" + (" +rec" if record else "")
            rows.append(launch(label, config, duration * scale, mode, record, repeat, tmp))
        print("\nLockstep launches (fastest of", repeat, "each):")
        print(f"{'run':<24} {'rtf':>6} {'ms/step':>8} {'deliv/step':>10} {'world':>7} "
              f"{'agents':>7} {'rec':>6} {'RSS mean':>9} {'RSS max':>8} {'start s':>8}")
        print(f"{'':<24} {'':>6} {'':>8} {'':>10} {'CPU ms/step':>22} {'':>6} {'MB':>9}")
        for r in rows:
            star = "*" if r["foreign"] > 0.1 else " "
            print(f"{r['label']:<23}{star} {r['rtf']:>6.2f} {r['ms_step']:>8.2f} "
                  f"{_f(r['deliveries'], '.0f'):>10} {_f(r['cpu_world']):>7} "
                  f"{_f(r['cpu_agents']):>7} {_f(r['cpu_recorder']):>6} "
                  f"{r['rss_mean']:>9.1f} {r['rss_max']:>8.1f} {_f(r['start_up'], '.1f'):>8}")
        rt = launch_once("swarm_50 realtime", SCENARIOS["swarm_50"][0],
                         [f"scenario.duration={10 * scale}"], dict(os.environ), 900,
                         args=("--mode", "realtime"))
        rts = LAST_SUMMARY.get("swarm_50 realtime", {}).get("realtime")
        rec = next(r for r in rows if r["label"] == "swarm_100 sensor +rec")
        counts = log_counts(rec["log"]) if rec["log"] else Counter()
    print_rest(rows, rt, rts, rec, counts, fl)
    return 0


def print_rest(rows, rt, rts, rec, counts: Counter, fl) -> None:
    steps = rec["summary"].get("steps", 0)
    n = rec["summary"].get("agents", 0)
    if rts is not None:
        late = rts["missed_deadline"] / max(50 * rt.steps, 1)
        print(f"\nRealtime swarm_50 at 100 Hz: {rts['missed_deadline']} of {50 * rt.steps} "
              f"agent-steps missed their deadline ({100 * late:.2f} %), {rts['overruns']} "
              "overruns of the world's clock")
    else:
        late = float("nan")
        print("\nRealtime swarm_50: the launch did not report deadlines")
    sent = {"sense": n * steps, "beacon": n * steps, "cmd": n * steps, "state": steps + 1}
    print("\nRecorded swarm_100 lockstep run: messages in the log / messages sent")
    for kind, want in sent.items():
        print(f"  {kind:<8} {counts.get(kind, 0):>8} / {want:<8}"
              + ("" if counts.get(kind, 0) == want else "   MISSING"))
    by = {r["label"]: r for r in rows}
    print("\nTargets:")
    for what, label, key, op, value in TARGETS:
        got = by[label][key]
        ok = got is not None and (got >= value if op == ">=" else got <= value if op == "<="
                                  else got < value)
        print(f"  {what:<55} {op} {value:<5g} measured {_f(got)}  "
              f"{'met' if ok else 'NOT met'}")
    rec_cost = 1 - by["paper_10 sensor +rec"]["rtf"] / by["paper_10 sensor"]["rtf"]
    print(f"  {'recorder cost on the ten-agent run':<55} <= 25 %  measured "
          f"{100 * rec_cost:.0f} %  {'met' if rec_cost <= 0.25 else 'NOT met'}")
    print(f"  {'realtime swarm_50 late agent-steps':<55} <= 1 %   measured "
          f"{100 * late:.2f} %  {'met' if late <= 0.01 else 'NOT met'}")
    floor10 = next(m for m in fl if m["n"] == 10 and m["peers"] == 2)
    share = by["paper_10 sensor"]["rtf"] / floor10["rtf"]
    print(f"  {'runtime / graph-scoped floor, ten agents':<55} >= 75 %  measured "
          f"{100 * share:.0f} %  {'met' if share >= 0.75 else 'NOT met'}")


if __name__ == "__main__":
    sys.exit(main())
