"""Figures of a sweep, from its results.csv: one curve per method, the spread over seeds
(and over the other varied keys) as a band from min to max; and for a grid over exactly two
keys, heat maps over key 1 x key 2 (one panel per method)."""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from world.scenario.reference import axis_label  # noqa: E402


def _read(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def _num(s: str) -> float:
    return float(s) if s not in ("", "None") else float("nan")


def write_sweep_figures(results: Path, out: Path, varied: list[str], d: float,
                        eps_marks: Sequence[tuple[float, str]] = ()) -> list[Path]:
    """Every figure of the sweep; ``eps_marks`` (value, label) are drawn on an epsilon axis of
    a heat map (the epsilon bounds of Theorem 3)."""
    cols, rows = _read(results)
    written = _curves(rows, out, varied, d)
    if len(varied) == 2 and rows:
        written += write_heatmaps(rows, varied[0], varied[1], d, out, eps_marks)
    return written


def _curves(rows: list[dict[str, str]], out: Path, varied: list[str], d: float) -> list[Path]:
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
        ax.set(xlabel=axis_label(key), ylabel="min distance [m]",
               title="Minimum distance (band: spread)")
        ax.legend()
        written.append(_save(fig, out / f"min_distance_vs_{name}.png"))

        fig, ax = plt.subplots(figsize=(7, 5))
        for m in methods:
            rate = [np.mean([json.loads(r["collisions"]) != [] for r in groups[(m, x)]])
                    if groups.get((m, x)) else np.nan for x in xs]
            ax.plot(xs, rate, marker="o", label=m)
        ax.set(xlabel=axis_label(key), ylabel="fraction of runs", ylim=(-0.05, 1.05),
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
        a2.set(xlabel=axis_label(key), ylabel="convergence rate", ylim=(-0.05, 1.05))
        a1.legend()
        written.append(_save(fig, out / f"convergence_vs_{name}.png"))
    return written


# --- heat maps (a grid over two keys) --------------------------------------------------------

MAPS = {  # metric -> (title, colour bar label)
    "min_distance": ("min distance, worst over seeds [m]", "min distance [m]"),
    "collision_rate": ("collision rate (runs within d)", "fraction of runs"),
}


def heat_grid(rows: list[dict[str, str]], key_x: str, key_y: str, method: str, metric: str
              ) -> tuple[list[float], list[float], np.ndarray]:
    """The values of ``key_x`` and ``key_y`` and the map ``Z[iy, ix]`` of one method,
    aggregated over seeds: the smallest min distance (the worst seed), or the fraction of runs
    that came within d. NaN where the CSV has no run."""
    xs = sorted({float(r[key_x]) for r in rows})
    ys = sorted({float(r[key_y]) for r in rows})
    cells: dict[tuple[float, float], list[dict[str, str]]] = defaultdict(list)
    for r in rows:
        if r["method"] == method:
            cells[(float(r[key_x]), float(r[key_y]))].append(r)
    z = np.full((len(ys), len(xs)), np.nan)
    for iy, y in enumerate(ys):
        for ix, x in enumerate(xs):
            runs = cells.get((x, y))
            if not runs:
                continue
            if metric == "min_distance":
                z[iy, ix] = np.nanmin([_num(r["min_distance"]) for r in runs])
            else:
                z[iy, ix] = np.mean([json.loads(r["collisions"]) != [] for r in runs])
    return xs, ys, z


def write_heatmaps(rows: list[dict[str, str]], key_x: str, key_y: str, d: float, out: Path,
                   eps_marks: Sequence[tuple[float, str]] = ()) -> list[Path]:
    """``min_distance_map_X_x_Y.png`` and ``collision_rate_map_X_x_Y.png``: one panel per
    method, key_x across, key_y up. The min-distance colours turn red below d."""
    from matplotlib.colors import TwoSlopeNorm

    methods = sorted({r["method"] for r in rows})
    seeds = len({r["seed"] for r in rows})
    name = f"{key_x.replace('.', '_')}_x_{key_y.replace('.', '_')}"
    written = []
    for metric, (title, label) in MAPS.items():
        grids = {m: heat_grid(rows, key_x, key_y, m, metric) for m in methods}
        fig, axes = plt.subplots(1, len(methods), figsize=(5.2 * len(methods), 4.4),
                                 squeeze=False, sharey=True)
        if metric == "min_distance":
            top = max(d * 1.5, *(np.nanmax(z) for *_, z in grids.values() if
                                 np.isfinite(z).any()))
            norm, cmap = TwoSlopeNorm(vmin=0.0, vcenter=d, vmax=top), "RdBu"
        else:
            norm, cmap = None, "Reds"
        for ax, m in zip(axes[0], methods, strict=True):
            xs, ys, z = grids[m]
            mesh = ax.pcolormesh(_edges(xs), _edges(ys), z, cmap=cmap, norm=norm,
                                 vmin=None if norm else 0.0, vmax=None if norm else 1.0,
                                 shading="flat")
            if metric == "min_distance" and len(xs) > 1 and len(ys) > 1:
                ax.contour(xs, ys, z, levels=[d], colors="k", linewidths=1.2)
            _mark_eps(ax, key_x, key_y, eps_marks, _edges(xs), _edges(ys))
            ax.set(xlabel=axis_label(key_x), title=f"{m}: {title}")
            bar = fig.colorbar(mesh, ax=ax, label=label)
            if metric == "min_distance":
                bar.ax.axhline(d, color="k", lw=1.2)
        axes[0][0].set_ylabel(axis_label(key_y))
        fig.suptitle(f"{seeds} seed{'s' if seeds != 1 else ''} per cell"
                     + (f"; black line: min distance = d = {d:g} m"
                        if metric == "min_distance" else ""), fontsize=9)
        written.append(_save(fig, out / f"{metric}_map_{name}.png"))
    return written


def _edges(values: list[float]) -> np.ndarray:
    """Cell edges around sorted centres (half-way between neighbours)."""
    v = np.asarray(values, dtype=float)
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = (v[1:] + v[:-1]) / 2
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def _mark_eps(ax, key_x: str, key_y: str, marks: Sequence[tuple[float, str]],
              x_edges: np.ndarray, y_edges: np.ndarray) -> None:
    """Dashed lines at the epsilon bounds that fall inside the map."""
    box = {"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8}
    for n, (value, label) in enumerate(marks):
        side = 0.98 if n % 2 == 0 else 0.02  # close bounds: labels on alternate sides
        if key_y == "controller.epsilon" and y_edges[0] <= value <= y_edges[-1]:
            ax.axhline(value, color="k", ls="--", lw=1)
            ax.annotate(label, (side, value), xycoords=("axes fraction", "data"), fontsize=7,
                        ha="right" if n % 2 == 0 else "left", va="bottom", bbox=box)
        elif key_x == "controller.epsilon" and x_edges[0] <= value <= x_edges[-1]:
            ax.axvline(value, color="k", ls="--", lw=1)
            ax.annotate(label, (value, side), xycoords=("data", "axes fraction"), fontsize=7,
                        ha="left", va="top" if n % 2 == 0 else "bottom", rotation=90,
                        bbox=box)


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
