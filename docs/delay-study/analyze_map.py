"""Numbers of the delay map in docs/delay-study.md, read from a map's results.csv (csv module
only): a grid over latency.peer.delay x controller.epsilon, methods and seeds.

    python docs/delay-study/analyze_map.py docs/delay-study/ten-peer-epsilon-map-beacons

"Violated" means min_distance <= d (0.5 m) in a run, as the sweep's collision column does.
THEOREM3 holds Theorem 3's epsilon bound for rho = 1..4 with the paper's D, d, M1, M2
(agent/bounds.py's formula: 28.59, 16.75, 11.84, 9.16, ..., 4.29 for rho = 9).
"""

from __future__ import annotations

import csv
import math
import sys
from collections import defaultdict
from pathlib import Path

D_SAFE = 0.5
D, M1, M2 = 1.0, 0.9, 2.0
K = 4 * M1**2 * D**2 / (D**2 - D_SAFE**2) + math.sqrt(2) * D * M2
THEOREM3 = {rho: 2 * K / (D_SAFE**2 * (2 + (rho - 1) * math.sqrt(2))) for rho in range(1, 10)}
OTHER = ("eps_below_theorem3", "eps_below_theorem2", "amax_during_rvf", "speed_above_M1bar",
         "sensing_range_below_D", "sensor_noise", "assumption1", "assumption2", "assumption3")


def load(folder: Path) -> list[dict[str, str]]:
    with open(folder / "results.csv", newline="") as f:
        return list(csv.DictReader(f))


def violated(r: dict[str, str]) -> bool:
    return float(r["min_distance"]) <= D_SAFE


def table(rows: list[dict[str, str]], method: str) -> None:
    """Per epsilon: runs violating d out of all, the smallest delay where some seed does, the
    largest delay up to which every run keeps d, and the worst min distance."""
    cells: dict[float, dict[float, list[dict[str, str]]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        if r["method"] == method:
            cells[float(r["controller.epsilon"])][float(r["latency.peer.delay"])].append(r)
    print(f"### {method}\n")
    print("| epsilon | Theorem 3 covers | runs violating d | first delay violated | "
          "kept d up to | worst min distance [m] | converged |")
    print("|---|---|---|---|---|---|---|")
    for eps in sorted(cells):
        by_delay = cells[eps]
        delays = sorted(by_delay)
        runs = [r for x in delays for r in by_delay[x]]
        bad = [x for x in delays if any(violated(r) for r in by_delay[x])]
        kept = [x for x in delays if x < (bad[0] if bad else float("inf"))]
        # Theorem 3 covers an encounter with rho agents when eps is above its bound for rho
        rho = min((k for k, b in THEOREM3.items() if eps > b), default=None)
        where = "no rho" if rho is None else "every rho" if rho == 1 else f"rho >= {rho}"
        print(f"| {eps:g} | {where} | {sum(map(violated, runs))}/{len(runs)} | "
              f"{f'{bad[0]:g} s' if bad else 'none'} | "
              f"{f'{kept[-1]:g} s' if kept else '-'} | "
              f"{min(float(r['min_distance']) for r in runs):.3f} | "
              f"{sum(r['converged'] == 'True' for r in runs)}/{len(runs)} |")
    print()


def audit(rows: list[dict[str, str]]) -> None:
    """RVF runs whose epsilon is above Theorem 3's bound for every rho met
    (eps_below_theorem3 empty): which other assumptions they broke, and how many violated d;
    and the runs where latency was the only assumption broken."""
    rvf = [r for r in rows if r["method"] == "rvf"]
    above = [r for r in rvf if not r["audit_eps_below_theorem3"]]
    print(f"RVF runs: {len(rvf)}; epsilon above Theorem 3's bound for every rho met: "
          f"{len(above)}, of which {sum(map(violated, above))} violated d")
    only_latency = [r for r in above if not any(r[f"audit_{c}"] for c in OTHER)]
    print(f"  ... and latency the only assumption broken: {len(only_latency)}, of which "
          f"{sum(map(violated, only_latency))} violated d")
    flags: dict[str, int] = defaultdict(int)
    for r in above:
        for c in OTHER:
            flags[c] += bool(r[f"audit_{c}"])
    print("  other flags among them:", dict(flags))
    bad_above = [r for r in above if violated(r)]
    zero = [r for r in bad_above if float(r["latency.peer.delay"]) == 0.0]
    print(f"  violated d with epsilon above the bound at peer delay 0 (jitter and loss "
          f"only): {len(zero)}")
    verdicts: dict[tuple[str, str], int] = defaultdict(int)
    for r in rows:
        verdicts[(r["method"], r["audit_verdict"])] += 1
    for (m, v), n in sorted(verdicts.items()):
        print(f"  {m}: {v}: {n}")
    print()


def main(folders: list[str]) -> None:
    for folder in map(Path, folders):
        rows = load(folder)
        print(f"## {folder.name}: {len(rows)} runs\n")
        for m in sorted({r["method"] for r in rows}):
            table(rows, m)
        audit(rows)


if __name__ == "__main__":
    main(sys.argv[1:])
