"""The evidence of docs/heterogeneous.md: seeded random heterogeneous scenes on the batched
engine, in settings (``with_setting``): each agent at F x the largest of its pairs' own bounds
("pair_F"), every agent at F x the homogeneous Theorem 2 bound of the team's mean values
("mean_F"), with the a_max bound off ("_no_amax": the theorems' u = gamma + beta), with
alpha = 1 ("_alpha1": M1bar = M1 + 1), or no avoidance ("none"). One CSV row per run
(runs_KIND.csv.gz), the tables of the doc (tables_KIND.md) and the figure of the required
epsilon against a pair's mix (bound_mix.png):

    .venv/bin/python docs/hetero-study/study.py --families 10 --scenes 100
    .venv/bin/python docs/hetero-study/study.py --kind pairs --families 10 --scenes 100
    .venv/bin/python docs/hetero-study/study.py --settings none --tag _none

A scene: n agents of a formation graph family (a random directed spanning tree plus random
extra edges, each edge's c_ji from a random target layout whose points are farther apart than
every D: Assumption 2), starts that turn the target layout by 0.8 to 1.2 half-turns about
the middle, each moved by up to 0.4 m per coordinate, farther apart than every D (Assumption
3), so that every agent crosses the middle among the others, and per
agent M1 ~ U(0.4, 1.0), M2 = M1 x U(2.2, 3.5), a_max = M2 x U(1.0, 1.6) (so a_max > 2 M1),
eta ~ U(0.6, 1.4), radius ~ U(0.15, 0.45), D ~ U(1.1, 1.6): every d_ab = r_a + r_b <= 0.9 m
is below every D. A family is one batch shape (the engine runs one graph per batch); its
scenes differ in everything else. A pair scene (``--kind pairs``): two such agents swapping
places as in Section 4.1 (``pair_scene``).
"""

from __future__ import annotations

import argparse
import csv
import gzip
import sys
import time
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
SETTINGS = ("pair_1.05", "pair_0.5", "mean_1.05", "pair_1.05_no_amax", "pair_0.5_no_amax",
            "pair_1.05_no_amax_alpha1")
CHECKED = ("pair_1.05", "mean_1.05", "pair_1.05_no_amax", "pair_1.05_no_amax_alpha1")
PAIR_SETTINGS = ("pair_1.05", "pair_0.5", "pair_0.2", "mean_1.05", "pair_1.05_no_amax",
                 "pair_0.5_no_amax", "pair_0.2_no_amax", "mean_1.05_no_amax")
PAIR_CHECKED = ("pair_1.05", "mean_1.05", "pair_1.05_no_amax", "pair_0.5_no_amax",
                "pair_0.2_no_amax", "mean_1.05_no_amax")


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


def scene(fam: dict, f: int, s: int, g: np.random.Generator | None = None,
          start: np.ndarray | None = None) -> dict:
    """Scene s of family f: starts and per-agent values (epsilon left to the setting)."""
    g = np.random.default_rng([f, s]) if g is None else g
    while start is None:  # the targets turned by about half a turn: everyone crosses the middle
        th = g.uniform(0.8 * np.pi, 1.2 * np.pi)
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        start = np.round(fam["target"] @ rot.T + g.uniform(-0.4, 0.4, (N, 2)), 4)
        gaps = np.hypot(*(start[:, None, :] - start[None, :, :]).transpose(2, 0, 1))
        if gaps[np.triu_indices(N, 1)].min() <= SEP_START:
            start = None
    agents = []
    for k in range(len(start)):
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


def pair_family(f: int) -> dict:
    """Pair family f: two agents that swap places as in Section 4.1, c_21 = (-L, 0) with
    L ~ U(2.5, 4.5) (Assumption 2 for every D below 1.6)."""
    L = round(float(np.random.default_rng(2000 + f).uniform(2.5, 4.5)), 3)
    return {"target": None, "edges": [{"from": 2, "to": 1, "c": [-L, 0.0]},
                                      {"from": 1, "to": 2, "c": [L, 0.0]}]}


def pair_scene(fam: dict, f: int, s: int) -> dict:
    """Pair scene s: agent 1 at (x0, y0), agent 2 at -(x0, y0) with x0 ~ U(2, 4) and a
    lateral offset y0 ~ U(-0.3, 0.3) (a head-on approach, not quite on the axis), each agent's
    values drawn as in a team scene."""
    g = np.random.default_rng([5000 + f, s])
    x0, y0 = round(float(g.uniform(2.0, 4.0)), 4), round(float(g.uniform(-0.3, 0.3)), 4)
    data = scene({"target": np.array([[x0, y0], [-x0, -y0]]), "edges": fam["edges"]}, f, s,
                 g=g, start=np.array([[x0, y0], [-x0, -y0]]))
    return {**data, "scenario": {**data["scenario"], "name": f"hetero-pair-f{f}-s{s}"}}


def mean_bound(data: dict) -> float:
    """Theorem 2 of the homogeneous team of the mean values (d = 2 x the mean radius)."""
    a = data["agents"]
    mean = {k: float(np.mean([x[k] for x in a])) for k in ("D", "radius", "M1", "M2")}
    return bounds.theorem2(mean["D"], 2 * mean["radius"], mean["M1"], mean["M2"])


def with_setting(data: dict, setting: str) -> dict:
    """The scene in a setting: "none" (no avoidance), or "pair_F" (each agent F x the largest
    of its pairs' own bounds) or "mean_F" (every agent F x the homogeneous bound of the mean
    values), then "_no_amax" (the a_max bound off) and "_alpha1" (alpha = 1)."""
    c = dict(data["controller"])
    name = {**data["scenario"], "name": f"{data['scenario']['name']}-{setting}"}
    if setting == "none":  # no avoidance at all: what the scenes do without it
        return {**data, "controller": c, "scenario": {**name, "method": "none"}}
    bound, factor = setting.split("_")[0], float(setting.split("_")[1])
    if bound == "pair" and factor >= 1:
        c["epsilon_margin"] = factor
    elif bound == "pair":  # the loader's margin is >= 1: each agent's 1.05x, scaled
        sc = scenario.from_dict({**data, "controller": {**c, "epsilon_margin": 1.05}})
        agents = [{**a, "epsilon": p.epsilon * (factor / 1.05)}
                  for a, p in zip(sorted(data["agents"], key=lambda a: a["id"]), sc.laws,
                                  strict=True)]
        data = {**data, "agents": agents}
    else:
        c["epsilon"] = factor * mean_bound(data)
    if "no_amax" in setting:
        c["a_max_enabled"] = False
    if setting.endswith("alpha1"):  # M1bar = M1 + 1 in every pair's bound (Proposition 1)
        c["alpha"] = 1.0
    return {**data, "controller": c, "scenario": name}


def run_family(job: tuple[int, int, str, tuple[str, ...]]) -> list[dict]:
    """Every scene of family f, in every setting: one batch per setting."""
    f, scenes, kind, settings = job
    fam, make = (family(f), scene) if kind == "teams" else (pair_family(f), pair_scene)
    rows = []
    for setting in settings:
        scs = [scenario.from_dict(with_setting(make(fam, f, s), setting),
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
            "final_error": out["final_formation_error"], "max_speed": out["max_speed"],
            "eps_min": min(eps), "eps_max": max(eps), "checks": ";".join(checks),
            "verdict": out["audit"]["verdict"]}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--families", type=int, default=10)
    p.add_argument("--scenes", type=int, default=100, help="scenes per family")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path(__file__).parent)
    p.add_argument("--kind", choices=("teams", "pairs"), default="teams",
                   help=f"teams of {N} agents, or pairs swapping places (Theorem 2's setting)")
    p.add_argument("--settings", nargs="+", help="the settings to run (default: all of the "
                   "kind's)")
    p.add_argument("--tag", default="", help="appended to the output files' names")
    args = p.parse_args()
    args.settings = tuple(args.settings or (SETTINGS if args.kind == "teams"
                                            else PAIR_SETTINGS))
    t0 = time.time()
    rows: list[dict] = []
    jobs = [(f, args.scenes, args.kind, args.settings) for f in range(args.families)]
    with ProcessPoolExecutor(args.jobs) as pool:
        for part in pool.map(run_family, jobs):
            rows += part
    wall = time.time() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    name = f"{args.kind}{args.tag}"
    with gzip.open(args.out / f"runs_{name}.csv.gz", "wt", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    text = tables(rows, wall, args)
    (args.out / f"tables_{name}.md").write_text(text)
    figure(args.out / "bound_mix.png")
    print(text)
    return 0


def tables(rows: list[dict], wall: float, args) -> str:
    scenes = args.families * args.scenes
    n = N if args.kind == "teams" else 2
    out = [f"{scenes} scenes ({args.families} families x {args.scenes}), {n} agents, "
           f"{DURATION:g} s at dt = 0.01, {len(rows)} runs on the batched engine in "
           f"{wall:.0f} s wall clock ({args.jobs} processes)", "",
           "| setting | scenes that break some d_ab | pairs broken | closest approach / d_ab "
           "(worst run) | converged (< 0.01 m) | median final error [m] |",
           "|---|---|---|---|---|---|"]
    for setting in args.settings:
        mine = [r for r in rows if r["setting"] == setting]
        worst = min((r["worst"] for r in mine if r["worst"] != ""), default=None)
        out.append(f"| {setting} | {sum(r['broke'] for r in mine)} of {len(mine)} | "
                   f"{sum(r['pairs_broken'] for r in mine)} | "
                   f"{'-' if worst is None else f'{worst:.3f}'} | "
                   f"{sum(bool(r['converged']) for r in mine)} | "
                   f"{np.median([r['final_error'] for r in mine]):.3g} |")
    checked = CHECKED if args.kind == "teams" else PAIR_CHECKED
    for setting in (x for x in checked if x in args.settings):
        mine = [r for r in rows if r["setting"] == setting]
        broke = [r for r in mine if r["broke"]]
        checks = sorted({c for r in mine for c in r["checks"].split(";") if c})
        out += ["", f"{setting}: the audit's broken assumptions, in the {len(broke)} runs that "
                f"break some d_ab and in all {len(mine)} (a run may break several)", "",
                "| check | runs that break d_ab | all runs |", "|---|---|---|"]
        for c in checks:
            out.append(f"| {c} | {sum(c in r['checks'].split(';') for r in broke)} | "
                       f"{sum(c in r['checks'].split(';') for r in mine)} |")
        out.append(f"| (none) | {sum(1 for r in broke if not r['checks'])} | "
                   f"{sum(1 for r in mine if not r['checks'])} |")
    return "\n".join(out) + "\n"


def pair_ratios(path: Path = Path(__file__).parent / "runs_pairs.csv.gz") -> None:
    """Per setting of the pair runs: the smallest closest approach over d_ab, its 1st
    percentile and median (d_ab from each scene's radii, drawn again: the scenes are seeded)."""
    dab = {}
    for f in range(10):
        fam = pair_family(f)
        for s in range(100):
            a = pair_scene(fam, f, s)["agents"]
            dab[(f, s)] = a[0]["radius"] + a[1]["radius"]
    with gzip.open(path, "rt", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for setting in PAIR_SETTINGS:
        r = [float(x["min_distance"]) / dab[(int(x["family"]), int(x["scene"]))]
             for x in rows if x["setting"] == setting]
        print(f"| {setting} | {min(r):.3f} | {np.percentile(r, 1):.3f} | {np.median(r):.3f} |")


def figure(path: Path) -> None:
    """Required epsilon (H6) of a pair against its mix: agent a has the paper's values (M1 =
    0.9, M2 = 2, D = 1, radius 0.25); agent b has M2_b = k x 2 with M1_b = k x 0.9 (the same
    2 M1 < M2 margin) and radius_b = q x 0.25, D_b = 1.6, for k in [0.4, 2] and a few q."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = np.linspace(0.4, 2.0, 161)
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    for q in (0.6, 1.0, 1.4, 1.8):
        d_ab = 0.25 + q * 0.25
        req = bounds.pair_theorem2(1.0, 1.6, d_ab, 0.9, 0.9 * k, 2.0, 2.0 * k)
        ax.plot(k, req, label=f"radius_b / radius_a = {q:g} (d_ab = {d_ab:.2f} m)")
    ax.axhline(bounds.theorem2(1.0, 0.5, 0.9, 2.0), color="grey", ls=":", lw=1,
               label="the paper's homogeneous pair (28.59)")
    ax.set_xlabel("M2_b / M2_a (and M1_b / M1_a)")
    ax.set_ylabel("required (eps_a + eps_b) / 2 (eq. H6)")
    ax.set_yscale("log")
    ax.set_title("Theorem 2 per pair against the pair's mix")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
