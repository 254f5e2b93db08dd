"""The real-delays study (docs/delay-study.md, "Real delays"): realtime launches of the paper's
scenarios at several loads, each replayed through the reference simulator with its own
measured message fates (exact) and drawn from their distributions (sampled, several seeds).

    python docs/delay-study/real_delays.py OUT_DIR [--loads 0,1,1.5,2] [--seeds 10]

Writes OUT_DIR/results.json (one record per launch), OUT_DIR/real_delays.md (the tables quoted
in the study) and OUT_DIR/real_delays.png (min distance: the real run, its exact replay and the
spread of the sampled replays, per load). Every launch is a real `formation launch --mode
realtime --load L --record`, every replay a `formation simulate --latency-from LOG --json`;
this script only runs them and tabulates what they print.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

SCENARIOS = {"two": "configs/paper_two_agents.toml", "ten": "configs/paper_ten_agents.toml"}
METHODS = ("rvf", "rpa")


def formation(*args: str) -> dict:
    r = subprocess.run([sys.executable, "-m", "tools", *args, "--json"], capture_output=True,
                       text=True)
    if r.returncode not in (0, 1):  # 1: the run went wrong for the control (a collision)
        raise SystemExit(f"formation {' '.join(args)}: status {r.returncode}: "
                         f"{r.stderr.strip().splitlines()[-1:]}")
    return json.loads(r.stdout)


def outcome(s: dict) -> dict:
    return {"min_distance": s["min_distance"], "collisions": len(s["collisions"] or []),
            "convergence_time": s["convergence_time"]}


def launch(name: str, method: str, load: float, out: Path, seeds: int) -> dict:
    log = out / f"{name}-{method}-load{load:g}.mcap"
    before = os.getloadavg()[0]
    t0 = time.monotonic()
    s = formation("launch", SCENARIOS[name], "--method", method, "--mode", "realtime",
                  "--load", f"{load:g}", "--record", str(log))
    wall = time.monotonic() - t0
    chans = s["delays"]["channels"]
    rec = {"scenario": name, "method": method, "load": load, "loadavg_before": before,
           "wall": wall, "real": outcome(s), "realtime": s["realtime"],
           "delays": {ch: {k: v for k, v in c.items() if k != "hist"} for ch, c in chans.items()}}
    exact = formation("simulate", SCENARIOS[name], "--method", method, "--latency-from", str(log))
    rec["exact"] = outcome(exact)
    rec["sampled"] = [outcome(formation("simulate", SCENARIOS[name], "--method", method,
                                        "--latency-from", str(log), "--latency-mode", "sampled",
                                        "--latency-seed", str(k)))
                      for k in range(seeds)]
    return rec


def table(records: list[dict]) -> str:
    rows = ["| scenario | method | load (CPUs) | 1-min load avg before | missed deadlines "
            "(agent-steps) | sense p50 / p99 / max (ms) | peer p50 / p99 / max (ms) | actuate "
            "p50 / p99 / max (ms) | late / never arrived (sense, peer, actuate) | real min d (m) "
            "| exact replay min d | sampled min d: min - max (median) | real inside sampled? "
            "| converged real / exact / sampled |",
            "|" + "---|" * 14]
    for r in records:
        d = r["delays"]
        ms = [f"{d[c]['p50']:.2f} / {d[c]['p99']:.2f} / {d[c]['max']:.1f}"
              for c in ("sense", "peer", "actuate")]
        late = ", ".join(f"{d[c]['late']}/{d[c]['never_arrived']}"
                         for c in ("sense", "peer", "actuate"))
        sm = sorted(x["min_distance"] for x in r["sampled"])
        inside = sm[0] <= r["real"]["min_distance"] <= sm[-1]
        conv = sum(x["convergence_time"] is not None for x in r["sampled"])
        rows.append(
            f"| {r['scenario']} | {r['method']} | {r['load']:g} | {r['loadavg_before']:.1f} | "
            f"{r['realtime']['missed_deadline']} | {' | '.join(ms)} | {late} | "
            f"{r['real']['min_distance']:.4f} | {r['exact']['min_distance']:.4f} | "
            f"{sm[0]:.4f} - {sm[-1]:.4f} ({sm[len(sm) // 2]:.4f}) | "
            f"{'yes' if inside else 'no'} | "
            f"{_conv(r['real'])} / {_conv(r['exact'])} / {conv} of {len(sm)} |")
    return "\n".join(rows)


def _conv(o: dict) -> str:
    t = o["convergence_time"]
    return "no" if t is None else f"{t:.2f} s"


def figure(records: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({r["scenario"] for r in records}, key=list(SCENARIOS).index)
    fig, axes = plt.subplots(1, len(names), figsize=(6 * len(names), 4.6), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        for k, method in enumerate(METHODS):
            rs = [r for r in records if r["scenario"] == name and r["method"] == method]
            x = [r["load"] + (k - 0.5) * 0.12 for r in rs]
            colour = f"C{k}"
            ax.boxplot([[s["min_distance"] for s in r["sampled"]] for r in rs], positions=x,
                       widths=0.1, manage_ticks=False, boxprops={"color": colour},
                       whiskerprops={"color": colour}, capprops={"color": colour},
                       medianprops={"color": colour}, showfliers=False, whis=(0, 100))
            ax.plot(x, [r["real"]["min_distance"] for r in rs], "o", color=colour,
                    label=f"{method}: real run")
            ax.plot(x, [r["exact"]["min_distance"] for r in rs], "x", color="k", ms=8,
                    label="exact replay" if k == 0 else None)
        ax.axhline(0.5, color="r", lw=0.8, ls="--", label="d = 0.5 m")
        ax.set_title(f"{name} agents, realtime at 100 Hz")
        ax.set_xlabel("--load (CPUs kept busy)")
        ax.set_ylabel("min distance (m)")
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=4)
    fig.suptitle("Real runs, their exact replay, and the spread of sampled replays (boxes: "
                 "min-max and quartiles)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--loads", default="0,1,1.5,2")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--scenarios", default="two,ten")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.json"
    records = json.loads(path.read_text()) if path.exists() else []
    done = {(r["scenario"], r["method"], r["load"]) for r in records}
    for name in a.scenarios.split(","):
        for load in (float(x) for x in a.loads.split(",")):
            for method in METHODS:
                if (name, method, load) in done:
                    continue
                print(f"{name} {method} load {load:g} ...", file=sys.stderr, flush=True)
                records.append(launch(name, method, load, out, a.seeds))
                path.write_text(json.dumps(records, indent=1))
    (out / "real_delays.md").write_text(table(records) + "\n")
    figure(records, out / "real_delays.png")
    print(table(records))
    return 0


if __name__ == "__main__":
    sys.exit(main())
