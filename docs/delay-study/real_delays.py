"""The real-delays study (docs/delay-study.md, "Real delays"): realtime launches of the paper's
scenarios at several loads, each fitted with the latency model (formation latency fit) and
replayed through the simulator with its own fates (exact), with draws of its fitted model
(sampled: stalls and bursts) and with independent per-message draws (independent: what the
model could do before it had bursts).

    python docs/delay-study/real_delays.py OUT_DIR [--loads 0,1,2] [--seeds 20] [--fit-seeds 100]
                                               [--draws 20]
    python docs/delay-study/real_delays.py OUT_DIR --launch-only      # launches alone, quiet
    python docs/delay-study/real_delays.py OUT_DIR --analyse-only     # the logs already there

Writes, in OUT_DIR: one log per launch (SCENARIO-METHOD-loadL.mcap), results.json (one record
per launch), real_delays.md (the tables quoted in the study) and real_delays.png (min
distance: the real run, its exact replay and the spreads of the fitted and independent
draws). Every launch is a real `formation launch --mode realtime --load L --record`, every
fit a `formation latency fit --json`, every replay a run of the reference simulator or of
the batched engine, which give the same numbers bit for bit.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

SCENARIOS = {"two": "configs/paper_two_agents.toml", "ten": "configs/paper_ten_agents.toml"}
METHODS = ("rvf", "rpa")
FACTOR = 1.5  # the burst statistics' target: draws within this factor of the real run's
BURSTS = ("sense_longest", "sense_half", "actuate_longest", "actuate_half")


def formation(*args: str) -> dict:
    r = subprocess.run([sys.executable, "-m", "tools", *args, "--json"], capture_output=True,
                       text=True)
    if r.returncode not in (0, 1):  # 1: the run went wrong for the control (a collision)
        raise SystemExit(f"formation {' '.join(args)}: status {r.returncode}: "
                         f"{r.stderr.strip().splitlines()[-1:]}")
    return json.loads(r.stdout)


def launch(name: str, method: str, load: float, log: Path) -> dict:
    before = os.getloadavg()[0]
    t0 = time.monotonic()
    s = formation("launch", SCENARIOS[name], "--method", method, "--mode", "realtime",
                  "--load", f"{load:g}", "--record", str(log), "--overwrite")
    return {"scenario": name, "method": method, "load": load, "loadavg_before": before,
            "loadavg_after": os.getloadavg()[0], "wall": time.monotonic() - t0,
            "realtime": s["realtime"],
            "real_run": {"min_distance": s["min_distance"],
                         "convergence_time": s["convergence_time"]}}


def analyse(rec: dict, log: Path, seeds: int, draws: int, fit_seeds: int) -> dict:
    """Fit, and replay: exact, sampled (``fit_seeds`` draws of the fit, on the batched
    engine) and independent (``seeds`` draws, on the reference)."""
    from tools.log.reader import open_log
    from world import metrics, scenario, simulator
    from world.batch import summarize_batch
    from world.fates import fates_from_log, sampled

    fit = formation("latency", "fit", str(log), "--draws", str(draws))
    rec["fit"] = {"notes": fit["notes"], "check": {k: v for k, v in fit["check"].items()
                                                   if k != "peer_links"}}
    lg = open_log(log)
    sc = scenario.load(SCENARIOS[rec["scenario"]], method=rec["method"])
    fates = fates_from_log(lg)
    exact = metrics.summarize(simulator.simulate(dataclasses.replace(sc, latency=fates)), sc)
    rec["exact"] = _outcome(exact)
    model = scenario.from_dict({**dict(sc.resolved), "latency": fit["latency"]},
                               where=str(log)).latency
    fitted = [dataclasses.replace(sc, latency=dataclasses.replace(model, seed=s, _memo={}))
              for s in range(fit_seeds)]
    rec["sampled"] = [_outcome(x) for x in summarize_batch(fitted)]
    rec["independent"] = [_outcome(metrics.summarize(simulator.simulate(
        dataclasses.replace(sc, latency=sampled(fates, sc.ids, s))), sc)) for s in range(seeds)]
    return rec


def _outcome(s: dict) -> dict:
    return {"min_distance": s["min_distance"], "collisions": len(s["collisions"] or []),
            "convergence_time": s["convergence_time"]}


def _spread(xs: list[dict]) -> tuple[float, float, float]:
    d = sorted(x["min_distance"] for x in xs)
    return d[0], d[len(d) // 2], d[-1]


def rank(real: float, draws: list[dict]) -> float:
    """Where the real run's min distance falls among the draws': the share below it (ties
    count half). Uniform over runs when the model is calibrated."""
    d = [x["min_distance"] for x in draws]
    return (sum(x < real for x in d) + 0.5 * sum(x == real for x in d)) / len(d)


def within(real: float, draws: list[float]) -> bool:
    """The draws' median within FACTOR of the real value (both 0 counts as within)."""
    med = sorted(draws)[len(draws) // 2]
    if real == 0 or med == 0:
        return real == med
    return 1 / FACTOR <= med / real <= FACTOR


def tables(records: list[dict]) -> str:
    out = ["| scenario | method | --load | load avg before, after | missed deadlines "
           "| real min d (m) | exact replay | fitted model, draws: min - max (median) "
           "| real inside? | real's rank among them | independent draws: min - max (median) "
           "| real inside? | real's rank among them |",
           "|" + "---|" * 13]
    for r in records:
        real = r["exact"]["min_distance"]
        f, i = _spread(r["sampled"]), _spread(r["independent"])
        out.append(f"| {r['scenario']} | {r['method']} | {r['load']:g} | "
                   f"{r['loadavg_before']:.1f}, {r.get('loadavg_after', float('nan')):.1f} | "
                   f"{r['realtime']['missed_deadline']} | "
                   f"{r['real_run']['min_distance']:.4f} | {real:.4f} | {f[0]:.4f} - {f[2]:.4f}"
                   f" ({f[1]:.4f}) | {'yes' if f[0] <= real <= f[2] else '**no**'} | "
                   f"{rank(real, r['sampled']):.2f} | "
                   f"{i[0]:.4f} - {i[2]:.4f} ({i[1]:.4f}) | "
                   f"{'yes' if i[0] <= real <= i[2] else 'no'} | "
                   f"{rank(real, r['independent']):.2f} |")
    n_f, n_i = (len(records[0][k]) if records else 0 for k in ("sampled", "independent"))
    inside = [sum(_inside(r, k) for r in records) for k in ("sampled", "independent")]
    out += ["", f"Real inside the spread: fitted {inside[0]} of {len(records)} ({n_f} draws "
            f"each), independent {inside[1]} of {len(records)} ({n_i} draws each). A "
            f"calibrated model leaves a run outside the [min, max] of S draws with probability "
            f"2 / (S + 1): {len(records) * 2 / (n_f + 1):.2f} and "
            f"{len(records) * 2 / (n_i + 1):.2f} of {len(records)} expected outside."]
    out += ["", "| scenario | method | --load | " + " | ".join(
        f"{k.replace('_', ' ')}: real / fitted draws median (min - max)" for k in BURSTS)
        + " | all within 1.5x? |", "|" + "---|" * (4 + len(BURSTS))]
    for r in records:
        c = r["fit"]["check"]
        cells, ok = [], True
        for k in BURSTS:
            d = c[k]["draws"]
            med = sorted(d)[len(d) // 2]
            ok &= within(c[k]["real"], d)
            cells.append(f"{_f(c[k]['real'])} / {_f(med)} ({_f(min(d))} - {_f(max(d))})")
        out.append(f"| {r['scenario']} | {r['method']} | {r['load']:g} | " + " | ".join(cells)
                   + f" | {'yes' if ok else '**no**'} |")
    return "\n".join(out)


def _inside(r: dict, key: str) -> bool:
    lo, _, hi = _spread(r[key])
    return lo <= r["exact"]["min_distance"] <= hi


def _f(x) -> str:
    return f"{x:.4f}" if isinstance(x, float) else str(x)


def figure(records: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({r["scenario"] for r in records}, key=list(SCENARIOS).index)
    fig, axes = plt.subplots(1, len(names), figsize=(6.5 * len(names), 4.8), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        for k, method in enumerate(METHODS):
            rs = [r for r in records if r["scenario"] == name and r["method"] == method]
            for j, (key, style) in enumerate((("sampled", "-"), ("independent", ":"))):
                x = [r["load"] + (k - 0.5) * 0.3 + (j - 0.5) * 0.1 for r in rs]
                colour = f"C{k}"
                ax.boxplot([[s["min_distance"] for s in r[key]] for r in rs], positions=x,
                           widths=0.08, manage_ticks=False, whis=(0, 100), showfliers=False,
                           boxprops={"color": colour, "linestyle": style},
                           whiskerprops={"color": colour, "linestyle": style},
                           capprops={"color": colour}, medianprops={"color": colour})
            x = [r["load"] + (k - 0.5) * 0.3 for r in rs]
            ax.plot(x, [r["exact"]["min_distance"] for r in rs], "o", color=f"C{k}", ms=7,
                    label=f"{method}: the real run (= its exact replay)")
        ax.axhline(0.5, color="r", lw=0.8, ls="--", label="d = 0.5 m")
        ax.set_title(f"{name} agents, realtime at 100 Hz")
        ax.set_xlabel("--load (CPUs kept busy beside the run)")
        ax.set_ylabel("min distance (m)")
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3)
    fig.suptitle("Real runs against draws of their fitted model (solid boxes) and independent "
                 "per-message draws (dotted): min - max and quartiles", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--loads", default="0,1,2")
    ap.add_argument("--seeds", type=int, default=20,
                    help="independent draws per launch (reference simulator)")
    ap.add_argument("--fit-seeds", type=int, default=100,
                    help="draws of the fitted model per launch (batched engine)")
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--scenarios", default="two,ten")
    ap.add_argument("--analyse-only", action="store_true",
                    help="no launch: fit and replay the logs already in OUT_DIR")
    ap.add_argument("--launch-only", action="store_true",
                    help="launch and record only (all launches first, on a quiet machine); "
                         "fit and replay later with --analyse-only")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.json"
    launched = {(r["scenario"], r["method"], r["load"]): r
                for r in (json.loads(path.read_text()) if path.exists() else [])}
    records = []
    for name in a.scenarios.split(","):
        for load in (float(x) for x in a.loads.split(",")):
            for method in METHODS:
                log = out / f"{name}-{method}-load{load:g}.mcap"
                print(f"{name} {method} load {load:g} ...", file=sys.stderr, flush=True)
                if a.analyse_only:
                    rec = _from_log(name, method, load, log, launched.get((name, method, load)))
                else:
                    rec = launch(name, method, load, log)
                records.append(rec if a.launch_only else
                               analyse(rec, log, a.seeds, a.draws, a.fit_seeds))
                path.write_text(json.dumps(records, indent=1))
    if a.launch_only:
        return 0
    (out / "real_delays.md").write_text(tables(records) + "\n")
    figure(records, out / "real_delays.png")
    print(tables(records))
    return 0


def _from_log(name: str, method: str, load: float, log: Path, before: dict | None) -> dict:
    """A launch's record: what results.json said of it, else what its log says."""
    keys = ("scenario", "method", "load", "loadavg_before", "wall", "realtime")
    if before is not None:
        return {**{k: before[k] for k in keys},
                "loadavg_after": before.get("loadavg_after", float("nan")),
                "real_run": before.get("real_run", before.get("real"))}
    s = formation("report", str(log))
    return {"scenario": name, "method": method, "load": load,
            "loadavg_before": float("nan"), "wall": s.get("wall_time", float("nan")),
            "realtime": s.get("realtime", {"missed_deadline": "?"}),
            "real_run": {"min_distance": s["min_distance"],
                         "convergence_time": s["convergence_time"]}}


if __name__ == "__main__":
    sys.exit(main())
