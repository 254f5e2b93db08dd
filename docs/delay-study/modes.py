"""The figure of docs/delay-study.md's "Which channel's delay breaks the avoidance" section.

    python docs/delay-study/modes.py docs/delay-study docs/img/delay-modes.png

Reads the four sweeps modes-ten-{peer,sense}-{sensor,beacons}/results.csv (csv module only)
and draws, per swept channel, the smallest and the mean minimum distance over the seeds
against the delay: one line per sensing mode and method, d = 0.5 m marked.
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

D_SAFE = 0.5
STYLE = {("sensor", "rvf"): ("C0", "-"), ("beacons", "rvf"): ("C0", "--"),
         ("sensor", "rpa"): ("C1", "-"), ("beacons", "rpa"): ("C1", "--")}


def series(path: Path) -> dict[str, list[tuple[float, float, float]]]:
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        key = (reader.fieldnames or [""])[0]
        by: dict[str, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
        for r in reader:
            by[r["method"]][float(r[key])].append(float(r["min_distance"]))
    return {m: [(x, min(v), sum(v) / len(v)) for x, v in sorted(pts.items())]
            for m, pts in by.items()}


def main(folder: str, out: str) -> int:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, channel in zip(axes, ("peer", "sense"), strict=True):
        for mode in ("sensor", "beacons"):
            got = series(Path(folder) / f"modes-ten-{channel}-{mode}" / "results.csv")
            for method, pts in sorted(got.items()):
                colour, ls = STYLE[(mode, method)]
                x = [p[0] for p in pts]
                ax.plot(x, [p[1] for p in pts], ls, color=colour, marker="o", ms=3,
                        label=f"{method.upper()}, {mode} mode: min over 5 seeds")
                ax.plot(x, [p[2] for p in pts], ls, color=colour, alpha=0.35, lw=1,
                        label=f"{method.upper()}, {mode} mode: mean")
        ax.axhline(D_SAFE, color="r", lw=0.8, ls=":", label="d = 0.5 m")
        ax.set_title(f"ten agents: {channel} delay (jitter 0.02 s, loss 0.05)")
        ax.set_xlabel(f"latency.{channel}.delay (s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("minimum pairwise distance (m)")
    axes[1].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
