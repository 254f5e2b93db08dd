"""The evidence of docs/heterogeneous.md: seeded random heterogeneous scenes on the batched
engine, each at 1.05x its per-pair bound (every agent "auto", epsilon_margin 1.05), at 0.5x,
at 1.05x the homogeneous Theorem 2 bound of the team's mean values, and at 1.05x its per-pair
bound with the a_max bound off (the theorems' u = gamma + beta). One CSV row per run
(runs.csv) and the tables of the doc (tables.md).

    .venv/bin/python docs/hetero-study/study.py --families 10 --scenes 100 --out docs/hetero-study

A scene: n agents of a formation graph family (a random directed spanning tree plus random
extra edges, each edge's c_ji from a random target layout whose points are farther apart than
every D: Assumption 2), starts that turn the target layout by 0.8 to 1.2 half-turns about
the middle, each moved by up to 0.4 m per coordinate, farther apart than every D (Assumption
3), so that every agent crosses the middle among the others, and per
agent M1 ~ U(0.4, 1.0), M2 = M1 x U(2.2, 3.5), a_max = M2 x U(1.0, 1.6) (so a_max > 2 M1),
eta ~ U(0.6, 1.4), radius ~ U(0.15, 0.45), D ~ U(1.1, 1.6): every d_ab = r_a + r_b <= 0.9 m
is below every D. A family is one batch shape (the engine runs one graph per batch); its
scenes differ in everything else.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from agent import bounds  # noqa: E402
from world import scenario  # noqa: E402
from world.batch import summarize_batch  # noqa: E402

N = 8
DURATION = 30.0
SEP_TARGET = 2.6  # [m] > the largest D (1.6): Assumption 2 for every edge
SEP_START = 1.7  # [m] > the largest D: Assumption 3 for every pair
SETTINGS = ("pair_1.05", "pair_0.5", "mean_1.05", "pair_1.05_no_amax")


def _spread(g: np.random.Generator, n: int, half: float, sep: float) -> np.ndarray:
    """n points in [-half, half]^2, pairwise farther than ``sep`` (rejection)."""
    while True:
        pts: list[np.ndarray] = []
        for _ in range(2000):
            p = g.uniform(-half, half, 2)
            if all(np.hypot(*(p - q)) > sep for q in pts):
                pts.append(p)
                if len(pts) == n:
                    return np.round(np.array(pts), 4)


def family(f: int) -> dict:
    """Family f: its graph (a spanning tree from a random root plus extra edges) and c_ji."""
    g = np.random.default_rng(1000 + f)
    target = _spread(g, N, 4.0, SEP_TARGET)
    order = g.permutation(N)
    edges = set()
    for k in range(1, N):  # each later agent listens to an earlier one: a spanning tree
        edges.add((int(order[g.integers(k)]), int(order[k])))
    for i in range(N):
        for j in range(N):
            if i != j and g.uniform() < 0.15:
                edges.add((j, i))
    return {"target": target, "edges": [{"from": j + 1, "to": i + 1,
                       "c": [float(target[i, 0] - target[j, 0]),
                             float(target[i, 1] - target[j, 1])]}
                      for j, i in sorted(edges)]}


def scene(fam: dict, f: int, s: int) -> dict:
    """Scene s of family f: starts and per-agent values (epsilon left to the setting)."""
    g = np.random.default_rng([f, s])
    while True:  # the target layout turned by about half a turn: every agent crosses the middle
        th = g.uniform(0.8 * np.pi, 1.2 * np.pi)
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        start = np.round(fam["target"] @ rot.T + g.uniform(-0.4, 0.4, (N, 2)), 4)
        gaps = np.hypot(*(start[:, None, :] - start[None, :, :]).transpose(2, 0, 1))
        if gaps[np.triu_indices(N, 1)].min() > SEP_START:
            break
    agents = []
    for k in range(N):
        M1 = round(float(g.uniform(0.4, 1.0)), 3)
        M2 = round(M1 * float(g.uniform(2.2, 3.5)), 3)
        agents.append({"id": k + 1, "position": [float(x) for x in start[k]],
                       "M1": M1, "M2": M2, "a_max": round(M2 * float(g.uniform(1.0, 1.6)), 3),
                       "eta": round(float(g.uniform(0.6, 1.4)), 3),
                       "radius": round(float(g.uniform(0.15, 0.45)), 3),
                       "D": round(float(g.uniform(1.1, 1.6)), 3)})
    return {"scenario": {"name": f"hetero-f{f}-s{s}", "method": "rvf", "dt": 0.01,
                         "duration": DURATION},
            "controller": {"D": 1.6, "d": 0.5, "M1": 0.9, "M2": 2.0, "eta": 1.0,
                           "epsilon": "auto", "a_max": 2.0},
            "agents": agents, "edges": fam["edges"]}


def mean_bound(data: dict) -> float:
    """Theorem 2 of the homogeneous team of the mean values (d = 2 x the mean radius)."""
    a = data["agents"]
    mean = {k: float(np.mean([x[k] for x in a])) for k in ("D", "radius", "M1", "M2")}
    return bounds.theorem2(mean["D"], 2 * mean["radius"], mean["M1"], mean["M2"])


def with_setting(data: dict, setting: str) -> dict:
    c = dict(data["controller"])
    if setting == "pair_0.5":  # the loader's margin is >= 1: each agent's 1.05x, halved
        sc = scenario.from_dict(with_setting(data, "pair_1.05"))
        agents = [{**a, "epsilon": p.epsilon * (0.5 / 1.05)}
                  for a, p in zip(sorted(data["agents"], key=lambda a: a["id"]), sc.laws,
                                  strict=True)]
        data = {**data, "agents": agents}
    elif setting == "mean_1.05":
        c["epsilon"] = 1.05 * mean_bound(data)
    else:
        c["epsilon_margin"] = 1.05
    if setting.endswith("no_amax"):
        c["a_max_enabled"] = False
    return {**data, "controller": c, "scenario": {**data["scenario"],
                                                   "name": f"{data['scenario']['name']}-{setting}"}}


def run_family(job: tuple[int, int]) -> list[dict]:
    """Every scene of family f, in every setting: one batch per setting."""
    f, scenes = job
    fam = family(f)
    rows = []
    for setting in SETTINGS:
        scs = [scenario.from_dict(with_setting(scene(fam, f, s), setting),
                                  where=f"family {f} scene {s}") for s in range(scenes)]
        for s, (sc, out) in enumerate(zip(scs, summarize_batch(scs), strict=True)):
            rows.append(_row(f, s, setting, sc, out))
    return rows


def _row(f: int, s: int, setting: str, sc, out: dict) -> dict:
    checks = sorted({b["assumption"] for b in out["audit"]["broken"]})
    eps = [p.epsilon for p in sc.laws]
    r, ix = sc.radius, {a: k for k, a in enumerate(sc.ids)}
    return {"family": f, "scene": s, "setting": setting, "broke": bool(out["collisions"]),
            "pairs_broken": len(out["collisions"]),
            "worst": min((c["min_distance"] / (r[ix[c["pair"][0]]] + r[ix[c["pair"][1]]])
                          for c in out["collisions"]), default=""),
            "min_distance": out["min_distance"], "converged": out["converged"],
            "eps_min": min(eps), "eps_max": max(eps), "checks": ";".join(checks),
            "verdict": out["audit"]["verdict"]}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--families", type=int, default=10)
    p.add_argument("--scenes", type=int, default=100, help="scenes per family")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path(__file__).parent)
    args = p.parse_args()
    t0 = time.time()
    rows: list[dict] = []
    with ProcessPoolExecutor(args.jobs) as pool:
        for part in pool.map(run_family, [(f, args.scenes) for f in range(args.families)]):
            rows += part
    wall = time.time() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (args.out / "tables.md").write_text(tables(rows, wall, args))
    print(tables(rows, wall, args))
    return 0


def tables(rows: list[dict], wall: float, args) -> str:
    scenes = args.families * args.scenes
    out = [f"{scenes} scenes ({args.families} graph families x {args.scenes}), {N} agents, "
           f"{DURATION:g} s at dt = 0.01, {len(rows)} runs on the batched engine in "
           f"{wall:.0f} s wall clock ({args.jobs} processes)", "",
           "| setting | scenes that break some d_ab | pairs broken | converged |",
           "|---|---|---|---|"]
    for setting in SETTINGS:
        mine = [r for r in rows if r["setting"] == setting]
        out.append(f"| {setting} | {sum(r['broke'] for r in mine)} of {len(mine)} | "
                   f"{sum(r['pairs_broken'] for r in mine)} | "
                   f"{sum(bool(r['converged']) for r in mine)} |")
    for setting in ("pair_1.05", "mean_1.05", "pair_1.05_no_amax"):
        broke = [r for r in rows if r["setting"] == setting and r["broke"]]
        tally = Counter(c for r in broke for c in r["checks"].split(";") if c)
        out += ["", f"The {len(broke)} runs of {setting} that break some d_ab: the audit's "
                "broken assumptions (a run may break several)", "",
                "| check | runs |", "|---|---|"]
        out += [f"| {c} | {k} |" for c, k in tally.most_common()]
        none = sum(1 for r in broke if not r["checks"])
        out.append(f"| (none reported) | {none} |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
