"""Figures of a sweep, from its results.csv: one curve per method, the spread over seeds
(and over the other varied keys) as a band from min to max."""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _read(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def _num(s: str) -> float:
    return float(s) if s not in ("", "None") else float("nan")


def write_sweep_figures(results: Path, out: Path, varied: list[str], d: float) -> list[Path]:
    cols, rows = _read(results)
    written = []
    methods = sorted({r["method"] for r in rows})
    for key in varied:
        groups: dict[tuple[str, float], list[dict[str, str]]] = defaultdict(list)
        for r in rows:
            groups[(r["method"], float(r[key]))].append(r)
        xs = sorted({x for _, x in groups})
        name = key.replace(".", "_")
        fig, ax = plt.subplots(figsize=(7, 5))
        for m in methods:
            vals = [[_num(r["min_distance"]) for r in groups.get((m, x), [])] for x in xs]
            mean = [np.nanmean(v) if v else np.nan for v in vals]
            ax.plot(xs, mean, marker="o", label=m)
            ax.fill_between(xs, [np.nanmin(v) if v else np.nan for v in vals],
                            [np.nanmax(v) if v else np.nan for v in vals], alpha=0.2)
        ax.axhline(d, color="m", ls="--", label=f"d = {d:g} m")
        ax.set(xlabel=key, ylabel="min distance [m]", title="Minimum distance (band: spread)")
        ax.legend()
        written.append(_save(fig, out / f"min_distance_vs_{name}.png"))

        fig, ax = plt.subplots(figsize=(7, 5))
        for m in methods:
            rate = [np.mean([json.loads(r["collisions"]) != [] for r in groups[(m, x)]])
                    if groups.get((m, x)) else np.nan for x in xs]
            ax.plot(xs, rate, marker="o", label=m)
        ax.set(xlabel=key, ylabel="fraction of runs", ylim=(-0.05, 1.05),
               title="Collision rate (some pair within d)")
        ax.legend()
        written.append(_save(fig, out / f"collision_rate_vs_{name}.png"))

        fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 7), sharex=True)
        for m in methods:
            t = [[_num(r["convergence_time"]) for r in groups.get((m, x), [])
                  if r["converged"] == "True"] for x in xs]
            a1.plot(xs, [np.mean(v) if v else np.nan for v in t], marker="o", label=m)
            a1.fill_between(xs, [min(v) if v else np.nan for v in t],
                            [max(v) if v else np.nan for v in t], alpha=0.2)
            rate = [np.mean([r["converged"] == "True" for r in groups[(m, x)]])
                    if groups.get((m, x)) else np.nan for x in xs]
            a2.plot(xs, rate, marker="o", label=m)
        a1.set(ylabel="convergence time [s]", title="Convergence (converged runs only)")
        a2.set(xlabel=key, ylabel="convergence rate", ylim=(-0.05, 1.05))
        a1.legend()
        written.append(_save(fig, out / f"convergence_vs_{name}.png"))
    return written


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
