"""The delay study revisited with process stalls (docs/delay-study.md, "The study with real
stalls"): the sensor-against-beacons comparison and the peer delay x epsilon map of the
ten-agent scenario, rerun on the batched engine with the stalls fitted to a realtime run
(``formation latency fit``) at 0, 1, 2 and 4 times their fitted rates.

    python docs/delay-study/stalls_study.py FIT.toml OUT [--factors 0,1,2,4] [--seeds 5]
    python docs/delay-study/stalls_study.py FIT.toml OUT --analyse-only

FIT.toml is what ``formation latency fit LOG --out FIT.toml`` wrote; only its stalls are
taken (the agents' own stalls, the world's and the shared events, every rate times the
factor), so that the swept channel keeps the study's J+L setting (jitter 0.02 s, loss 5 %)
and the comparison with the earlier sections is one change: the stalls. For each factor F
the script writes OUT/stalls-xF.toml (the paper's ten-agent scenario with those stalls) and
runs, with ``formation sweep --engine batch``:

- modes: peer delay 0 to 0.5 s by 0.05 s and sense delay 0 to 0.5 s by 0.1 s, J+L, RVF and
  RPA, ``--seeds`` seeds, in sensor and in beacon mode (OUT/xF-{peer,sense}-{sensor,beacons});
- map: peer delay 0 to 0.36 s by 0.04 s x epsilon 5 to 95 by 10, J+L, RVF, 3 seeds, in beacon
  mode (OUT/xF-map), the map of the earlier section on a coarser grid.

Then it writes OUT/stalls_study.md (the tables quoted in the study) and OUT/stalls_study.png.
"""

from __future__ import annotations

import argparse
import copy
import csv
import subprocess
import sys
import time
import tomllib
from collections import defaultdict
from pathlib import Path

import tomli_w

ROOT = Path(__file__).resolve().parents[2]
TEN = ROOT / "configs" / "paper_ten_agents.toml"
D_SAFE = 0.5
JL = ("jitter=0.02", "loss=0.05")
MODES = ("sensor", "beacons")
SWEEPS = {"peer": "latency.peer.delay=0:0.5:0.05", "sense": "latency.sense.delay=0:0.5:0.1"}
MAP = ("latency.peer.delay=0:0.36:0.04", "controller.epsilon=5:95:10")
THEOREM3_RHO1 = 28.59  # Theorem 2's bound (rho = 1), docs/delay-study.md


def scaled_stalls(fit: dict, factor: float) -> dict:
    """The fit's stalls with every rate times ``factor`` (0: none)."""
    lat = fit["latency"]
    out: dict = {"seed": lat.get("seed", 0)}
    if factor == 0:
        return out
    if "stalls" in lat:
        st = copy.deepcopy(lat["stalls"])
        for t in (st, st.get("world"), *st.get("agent", [])):
            if isinstance(t, dict) and "rate" in t:
                t["rate"] = t["rate"] * factor
        out["stalls"] = st
    if "shared_stalls" in lat:
        sh = copy.deepcopy(lat["shared_stalls"])
        sh["rate"] = sh["rate"] * factor
        out["shared_stalls"] = sh
    return out


def scenario_file(fit: dict, factor: float, out: Path) -> Path:
    data = tomllib.loads(TEN.read_text())
    data["latency"] = scaled_stalls(fit, factor)
    data.setdefault("scenario", {})["name"] = f"paper_ten_agents_stalls_x{factor:g}"
    path = out / f"stalls-x{factor:g}.toml"
    path.write_text(f"# {TEN.name} with the stalls of the fit, rates x {factor:g} "
                    "(docs/delay-study/stalls_study.py)\n" + tomli_w.dumps(data))
    return path


def sweep(config: Path, folder: Path, varies: tuple[str, ...], sets: list[str], methods: str,
          seeds: int) -> list[str]:
    cmd = ["formation", "sweep", str(config), *(a for v in varies for a in ("--vary", v)),
           "--methods", methods, "--seeds", str(seeds), *(a for s in sets for a in ("--set", s)),
           "--engine", "batch", "--jobs", "2", "--out", str(folder)]
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "tools", *cmd[1:]], capture_output=True, text=True,
                       cwd=ROOT)
    if r.returncode != 0:  # 1: some runs failed (sweep says which), 2: a bad argument
        raise SystemExit(f"{' '.join(cmd)}: status {r.returncode}: {r.stderr.strip()[-600:]}")
    print(f"  {time.monotonic() - t0:.0f} s: {' '.join(cmd)}", file=sys.stderr, flush=True)
    return cmd


def rows(folder: Path) -> list[dict[str, str]]:
    with open(folder / "results.csv", newline="") as f:
        return list(csv.DictReader(f))


def modes_table(out: Path, factors: list[float]) -> list[str]:
    lines = ["| stalls x | channel | mode | method | runs violating d | first d violation "
             "(s) | every seed violates from (s) | min distance at 0 s / 0.5 s (min over "
             "seeds) | converged |", "|" + "---|" * 9]
    for f in factors:
        for ch in SWEEPS:
            for mode in MODES:
                rs = rows(out / f"x{f:g}-{ch}-{mode}")
                key = f"latency.{ch}.delay"
                for method in ("rvf", "rpa"):
                    by: dict[float, list[dict]] = defaultdict(list)
                    for r in rs:
                        if r["method"] == method:
                            by[round(float(r[key]), 6)].append(r)
                    delays = sorted(by)
                    bad = [x for x in delays if any(_violated(r) for r in by[x])]
                    every = [x for x in delays if all(_violated(r) for r in by[x])]
                    n = sum(len(v) for v in by.values())
                    nbad = sum(_violated(r) for v in by.values() for r in v)
                    conv = sum(r["converged"] == "True" for v in by.values() for r in v)
                    lo = min(float(r["min_distance"]) for r in by[delays[0]])
                    hi = min(float(r["min_distance"]) for r in by[delays[-1]])
                    lines.append(f"| {f:g} | {ch} | {mode} | {method.upper()} | {nbad} of {n} "
                                 f"| {_first(bad)} | {_first(every)} | {lo:.3f} / {hi:.3f} | "
                                 f"{conv} of {n} |")
    return lines


def map_table(out: Path, factors: list[float]) -> list[str]:
    lines = ["| stalls x | runs violating d | with epsilon above Theorem 2's bound (35 to 95) "
             "| at epsilon = 5 | at zero delay | first delay at which every run violates "
             "| deepest min distance |", "|" + "---|" * 7]
    for f in factors:
        rs = rows(out / f"x{f:g}-map")
        above = [r for r in rs if float(r["epsilon"]) > THEOREM3_RHO1]
        at5 = [r for r in rs if float(r["epsilon"]) == 5.0]
        zero = [r for r in rs if float(r["latency.peer.delay"]) == 0.0]
        by: dict[float, list[dict]] = defaultdict(list)
        for r in rs:
            by[round(float(r["latency.peer.delay"]), 6)].append(r)
        every = [x for x in sorted(by) if all(_violated(r) for r in by[x])]
        lines.append(f"| {f:g} | {_share(rs)} | {_share(above)} | {_share(at5)} | "
                     f"{_share(zero)} | {_first(every)} | "
                     f"{min(float(r['min_distance']) for r in rs):.3f} m |")
    return lines


def _violated(r: dict[str, str]) -> bool:
    return float(r["min_distance"]) <= D_SAFE


def _share(rs: list[dict]) -> str:
    n = sum(_violated(r) for r in rs)
    return f"{n} of {len(rs)} ({n / max(1, len(rs)):.0%})"


def _first(xs: list[float]) -> str:
    return f"{xs[0]:g}" if xs else "none"


def figure(out: Path, factors: list[float]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharey=True, constrained_layout=True)
    for row, ch in enumerate(SWEEPS):
        for col, mode in enumerate(MODES):
            ax = axes[row][col]
            for k, f in enumerate(factors):
                rs = rows(out / f"x{f:g}-{ch}-{mode}")
                for method, style in (("rvf", "-"), ("rpa", "--")):
                    by: dict[float, list[float]] = defaultdict(list)
                    for r in rs:
                        if r["method"] == method:
                            by[float(r[f"latency.{ch}.delay"])].append(float(r["min_distance"]))
                    xs = sorted(by)
                    ax.plot(xs, [min(by[x]) for x in xs], style, color=f"C{k}", marker=".",
                            label=f"{method.upper()}, stalls x {f:g}")
            ax.axhline(D_SAFE, color="r", lw=0.8, ls=":", label="d = 0.5 m")
            ax.set_title(f"{ch} delay (J+L), {mode} mode", fontsize="medium")
            ax.set_xlabel(f"{ch} delay [s]")
            ax.set_ylabel("min distance, smallest over seeds [m]")
    axes[0][0].legend(fontsize=7, ncol=2)
    fig.suptitle("Ten agents: the delay study with the fitted stalls at 0, 1, 2 and 4 times "
                 "their rates")
    path = out / "stalls_study.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("fit", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--factors", default="0,1,2,4")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--analyse-only", action="store_true")
    a = ap.parse_args()
    fit = tomllib.loads(a.fit.read_text())
    factors = [float(x) for x in a.factors.split(",")]
    a.out.mkdir(parents=True, exist_ok=True)
    commands = []
    if not a.analyse_only:
        for f in factors:
            config = scenario_file(fit, f, a.out)
            for ch, vary in SWEEPS.items():
                for mode in MODES:
                    sets = [f"sensing.mode={mode}", *(f"latency.{ch}.{x}" for x in JL)]
                    commands.append(sweep(config, a.out / f"x{f:g}-{ch}-{mode}", (vary,), sets,
                                          "rvf,rpa", a.seeds))
            sets = ["sensing.mode=beacons", *(f"latency.peer.{x}" for x in JL)]
            commands.append(sweep(config, a.out / f"x{f:g}-map", MAP, sets, "rvf", 3))
        (a.out / "commands.txt").write_text("\n".join(" ".join(c) for c in commands) + "\n")
    text = "\n".join([*modes_table(a.out, factors), "", *map_table(a.out, factors)])
    (a.out / "stalls_study.md").write_text(text + "\n")
    figure(a.out, factors)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
