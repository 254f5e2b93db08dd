"""The histograms of a run's real delays, per channel (``formation report LOG --out DIR``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from agent.delays import BIN_MIN_US, BIN_RATIO, by_channel  # noqa: E402

CHANNELS = ("sense", "peer", "actuate")
WHAT = {"sense": "world -> agent (sense)", "peer": "agent -> agent (beacon)",
        "actuate": "agent -> world (command)"}


def write_delay_histograms(links: list[dict[str, Any]], out_dir: str | Path,
                           title: str) -> Path | None:
    """delay_histograms.png: one panel per channel, count against delay on log bins, with
    p50/p99 marked; None when nothing was measured."""
    chans = by_channel(links)
    chans = {ch: v for ch, v in chans.items() if v.count}
    if not chans:
        return None
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(len(CHANNELS), 1, figsize=(7.0, 7.5), constrained_layout=True)
    for ax, ch in zip(axes, CHANNELS, strict=True):
        link = chans.get(ch)
        ax.set_title(WHAT[ch], fontsize="medium")
        ax.set_xscale("log")
        ax.set_ylabel("messages")
        if link is None:
            ax.text(0.5, 0.5, "nothing measured", ha="center", va="center",
                    transform=ax.transAxes)
            continue
        bins = sorted(link.hist)
        lo = np.array([BIN_MIN_US * BIN_RATIO ** (b - 1) if b else BIN_MIN_US / BIN_RATIO
                       for b in bins]) / 1e3
        width = lo * (BIN_RATIO - 1.0)
        ax.bar(lo, [link.hist[b] for b in bins], width=width, align="edge", color="#4477aa")
        for q, style in ((0.5, "--"), (0.99, ":")):
            ax.axvline(link.quantile_us(q) / 1e3, color="#cc3311", linestyle=style,
                       label=f"p{int(q * 100)} {link.quantile_us(q) / 1e3:.3g} ms")
        ax.legend(fontsize="small", loc="upper right")
        ax.set_xlabel(f"delay [ms] ({link.count} messages, {link.late} too late for their "
                      "step)")
    fig.suptitle(f"Measured delays — {title}")
    path = out / "delay_histograms.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
