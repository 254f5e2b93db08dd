"""The burst structure of a realtime run, from its log alone (``formation report``): per
channel, which message of each link was stale (not used at its own step: late, or never
used), its longest stale run, and how many agents were stale at each step."""

from __future__ import annotations

from collections import Counter

from tools.log.fit import real_lags
from world.fates import fates_from_log
from world.latency_fit import runs

CHANNELS = ("sense", "actuate")


def burst_structure(log) -> dict | None:
    """None for a log that is not a realtime run's (its fates are its scenario's model)."""
    if log.meta.get("mode") != "realtime":
        return None
    sc = log.scenario
    fates = fates_from_log(log)
    if not fates.table:
        return None
    lags = real_lags(fates, sc)
    out: dict = {"steps": sc.steps, "dt": sc.dt, "agents": list(sc.ids)}
    for ch in CHANNELS:
        stale = lags[ch] != 0  # (agents, steps)
        lengths = [[n for _, n in runs(row)] for row in stale]
        together = stale.sum(axis=0)
        out[ch] = {
            "stale_share": float(stale.mean()),
            "longest_by_agent": {str(a): max(ls, default=0)
                                 for a, ls in zip(sc.ids, lengths, strict=True)},
            "longest": max((max(ls, default=0) for ls in lengths), default=0),
            "half_share": float((together * 2 >= len(sc.ids)).mean()),
            "run_lengths": {str(k): v for k, v in sorted(Counter(
                n for ls in lengths for n in ls).items())},
            "stale_agents": together.astype(int).tolist(),  # at each step
        }
        out[ch]["_matrix"] = stale
    return out


def public(structure: dict | None) -> dict | None:
    """The structure without its arrays (what --json prints)."""
    if structure is None:
        return None
    return {k: ({kk: vv for kk, vv in v.items() if not kk.startswith("_")}
                if isinstance(v, dict) else v) for k, v in structure.items()}


def text(structure: dict) -> list[str]:
    lines = []
    for ch in CHANNELS:
        c = structure[ch]
        worst = max(c["longest_by_agent"].items(), key=lambda kv: kv[1])
        lines.append(f"bursts {ch:<8} stale {c['stale_share']:.1%} of messages; longest stale run "
                     f"{c['longest']} steps (agent {worst[0]}); half the agents stale at once "
                     f"at {c['half_share']:.1%} of steps")
    return lines
