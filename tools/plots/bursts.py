"""A realtime run's bursts as a figure (``formation report LOG --out DIR``): per channel, the
stale messages of each agent's link over time, and how many agents were stale at each step."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

CHANNELS = ("sense", "actuate")  # tools.log.bursts.burst_structure's channels
WHAT = {"sense": "sense (world -> agent): steps an agent took no new sense",
        "actuate": "actuate (agent -> world): steps the world held an older command"}


def write_burst_figure(structure: dict, out_dir: str | Path, title: str) -> Path:
    """bursts.png: for each channel a raster (agent against time, dark where stale) and the
    number of agents stale at each step, with half of them marked."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ids, dt = structure["agents"], structure["dt"]
    steps = structure["steps"]
    fig, axes = plt.subplots(2 * len(CHANNELS), 1, figsize=(9.0, 2.2 + 2.6 * len(CHANNELS)),
                             constrained_layout=True,
                             gridspec_kw={"height_ratios": [3, 1.4] * len(CHANNELS)})
    t_end = steps * dt
    for k, ch in enumerate(CHANNELS):
        raster, count = axes[2 * k], axes[2 * k + 1]
        m = structure[ch]["_matrix"]  # (agents, steps): stale or not
        raster.imshow(m, aspect="auto", interpolation="nearest", cmap="Greys",
                      extent=(0, t_end, len(ids) - 0.5, -0.5), vmin=0, vmax=1)
        raster.set_yticks(range(len(ids)), [str(a) for a in ids], fontsize=7)
        raster.set_ylabel("agent")
        c = structure[ch]
        raster.set_title(f"{WHAT[ch]} — {c['stale_share']:.1%} stale, longest run "
                         f"{c['longest']} steps", fontsize="medium")
        t = np.arange(steps) * dt
        count.plot(t, c["stale_agents"], color="#4477aa", lw=0.6)
        count.axhline(len(ids) / 2, color="#cc3311", ls="--", lw=0.8,
                      label=f"half the agents ({c['half_share']:.1%} of steps)")
        count.set_ylim(0, len(ids))
        count.set_xlim(0, t_end)
        count.set_ylabel("stale agents")
        count.legend(fontsize="small", loc="upper right")
        raster.set_xlim(0, t_end)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"Bursts of a realtime run — {title}")
    path = out / "bursts.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
